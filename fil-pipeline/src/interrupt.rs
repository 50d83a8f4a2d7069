//! Stopping the running stages when the runner is interrupted (unix): each stage in a process group
//! of its own, the groups stopped on SIGINT or SIGTERM and, on Linux, by a warden process when the
//! runner dies of SIGKILL.

use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::Once;

const SIGINT: i32 = 2;
const SIGKILL: i32 = 9;
const SIGTERM: i32 = 15;
/// Most stages tracked at once (more run unprotected, still killed by the death signal).
const SLOTS: usize = 256;

/// Process group ids of the running stages (0: free slot).
static GROUPS: [AtomicI32; SLOTS] = [const { AtomicI32::new(0) }; SLOTS];

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

extern "C" {
    fn signal(signum: i32, handler: usize) -> usize;
    fn kill(pid: i32, sig: i32) -> i32;
    fn nanosleep(req: *const Timespec, rem: *mut Timespec) -> i32;
    fn write(fd: i32, buf: *const u8, count: usize) -> isize;
    fn _exit(status: i32) -> !;
}

fn signal_groups(sig: i32) {
    for g in &GROUPS {
        let pgid = g.load(Ordering::SeqCst);
        if pgid > 0 {
            // SAFETY: kill(2) is async-signal-safe; a negative pid names a process group.
            unsafe {
                kill(-pgid, sig);
            }
        }
    }
}

/// The handler: only async-signal-safe calls (atomics, kill, nanosleep, write, _exit).
extern "C" fn on_signal(sig: i32) {
    signal_groups(SIGTERM);
    let grace = Timespec {
        tv_sec: 0,
        tv_nsec: 200_000_000,
    };
    let msg =
        b"\nfil run: interrupted; stopped the running stages (nothing is recorded for them)\n";
    // SAFETY: nanosleep, write and _exit are async-signal-safe; the buffers outlive the calls.
    unsafe {
        nanosleep(&grace, std::ptr::null_mut());
        signal_groups(SIGKILL);
        write(2, msg.as_ptr(), msg.len());
        _exit(128 + sig);
    }
}

/// The signal that interrupted a runner whose stages are remote jobs (0: none yet).
static FLAGGED: AtomicI32 = AtomicI32::new(0);

/// The handler of a runner whose stages are remote jobs: it only notes the signal, and the
/// stage threads stop their jobs (HTTP calls, which a handler cannot make). A second signal
/// leaves at once.
extern "C" fn on_signal_flag(sig: i32) {
    if FLAGGED.swap(sig, Ordering::SeqCst) != 0 {
        let msg = b"\nfil run: interrupted again; left without waiting for the jobs to stop\n";
        // SAFETY: write and _exit are async-signal-safe; the buffer outlives the call.
        unsafe {
            write(2, msg.as_ptr(), msg.len());
            _exit(128 + sig);
        }
    }
}

/// Installs the noting handler for SIGINT and SIGTERM instead (once per process).
pub fn install_flag() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let handler = on_signal_flag as extern "C" fn(i32) as usize;
        // SAFETY: the handler only makes async-signal-safe calls.
        unsafe {
            signal(SIGINT, handler);
            signal(SIGTERM, handler);
        }
    });
}

/// The signal the noting handler saw (0: none).
pub fn flagged() -> i32 {
    FLAGGED.load(Ordering::SeqCst)
}

/// Installs the handler for SIGINT and SIGTERM (once per process).
pub fn install() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let handler = on_signal as extern "C" fn(i32) as usize;
        // SAFETY: the handler only makes async-signal-safe calls.
        unsafe {
            signal(SIGINT, handler);
            signal(SIGTERM, handler);
        }
    });
}

/// Tracks the process group `pgid` (a stage's pid, as it leads its own group) until the
/// returned guard is dropped; the warden, where there is one, tracks it too.
pub fn track(pgid: u32) -> Tracked {
    let Ok(pgid) = i32::try_from(pgid) else {
        return Tracked(None, 0);
    };
    let slot = GROUPS.iter().position(|g| {
        g.compare_exchange(0, pgid, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
    });
    #[cfg(target_os = "linux")]
    warden::tell(pgid);
    Tracked(slot, pgid)
}

/// A tracked process group; dropping it stops the tracking.
pub struct Tracked(Option<usize>, i32);

impl Drop for Tracked {
    fn drop(&mut self) {
        if let Some(i) = self.0 {
            GROUPS[i].store(0, Ordering::SeqCst);
        }
        #[cfg(target_os = "linux")]
        if self.1 > 0 {
            warden::tell(-self.1);
        }
    }
}

/// The runner's warden (Linux): a process forked from the runner before its first stage, that
/// outlives it. It holds the read end of a pipe whose only write end is the runner's; the
/// runner writes each stage's process group to it as the stage starts (`+pgid`, four bytes)
/// and ends (`-pgid`). However the runner ends, kill -9 included, the kernel closes the write
/// end: the warden reads the end of the file, stops the groups still listed (SIGTERM, then
/// SIGKILL 0.2 s later) and exits. So a stage's children go with it, which the stage's own
/// death signal cannot arrange.
#[cfg(target_os = "linux")]
pub mod warden {
    use super::{SIGKILL, SIGTERM, SLOTS};
    use std::sync::atomic::{AtomicI32, Ordering};
    use std::sync::Once;

    /// The runner's end of the pipe (-1: no warden).
    static PIPE: AtomicI32 = AtomicI32::new(-1);

    /// Descriptors the warden closes (all it may have inherited but its own).
    const MAX_FD: i32 = 4096;

    /// Starts the warden, once per process; without one (no pipe, no fork) the stages still
    /// have their death signal.
    pub fn start() {
        static ONCE: Once = Once::new();
        ONCE.call_once(|| {
            let mut fds = [0i32; 2];
            // SAFETY: pipe2 fills the two descriptors it is given room for.
            if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
                return;
            }
            let [read_end, write_end] = fds;
            // SAFETY: the child only makes async-signal-safe calls (close, signal, setpgid,
            // read, kill, nanosleep, _exit) on its own stack, as a child of a threaded
            // process must.
            match unsafe { libc::fork() } {
                0 => unsafe { watch(read_end) },
                -1 => unsafe {
                    libc::close(read_end);
                    libc::close(write_end);
                },
                _ => {
                    // SAFETY: the read end is the warden's alone.
                    unsafe { libc::close(read_end) };
                    PIPE.store(write_end, Ordering::SeqCst);
                }
            }
        });
    }

    /// Tells the warden a group started (`pgid > 0`) or ended (`-pgid`). A failed write (no
    /// warden, or a dead one) leaves the stage to its death signal.
    pub fn tell(group: i32) {
        let fd = PIPE.load(Ordering::SeqCst);
        if fd < 0 {
            return;
        }
        let bytes = group.to_ne_bytes();
        // SAFETY: writes four bytes from a live buffer; at most PIPE_BUF, so atomic.
        unsafe {
            libc::write(fd, bytes.as_ptr().cast(), bytes.len());
        }
    }

    /// The warden's life, in the forked child.
    unsafe fn watch(read_end: i32) -> ! {
        for fd in 0..MAX_FD {
            if fd != read_end {
                libc::close(fd);
            }
        }
        // Out of the terminal's signals and job control: it must outlive the runner.
        libc::setpgid(0, 0);
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT] {
            libc::signal(sig, libc::SIG_IGN);
        }
        let mut groups = [0i32; SLOTS];
        let mut record = [0u8; 4];
        loop {
            let n = libc::read(read_end, record.as_mut_ptr().cast(), record.len());
            if n == 4 {
                let g = i32::from_ne_bytes(record);
                if g > 0 {
                    if let Some(slot) = groups.iter_mut().find(|s| **s == 0) {
                        *slot = g;
                    }
                } else if let Some(slot) = groups.iter_mut().find(|s| **s == -g) {
                    *slot = 0;
                }
                continue;
            }
            if n < 0 && *libc::__errno_location() == libc::EINTR {
                continue;
            }
            break;
        }
        if groups.iter().any(|&g| g > 0) {
            for sig in [SIGTERM, SIGKILL] {
                for &g in &groups {
                    if g > 0 {
                        libc::kill(-g, sig);
                    }
                }
                if sig == SIGTERM {
                    let grace = libc::timespec {
                        tv_sec: 0,
                        tv_nsec: 200_000_000,
                    };
                    libc::nanosleep(&grace, std::ptr::null_mut());
                }
            }
        }
        libc::_exit(0)
    }
}

/// Makes `cmd` start its process in a new process group, sent SIGTERM (on Linux) when the
/// thread that started it, which waits for it, dies with the runner.
pub fn isolate(cmd: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    cmd.process_group(0);
    #[cfg(target_os = "linux")]
    {
        let parent = std::process::id() as i32;
        // SAFETY: runs between fork and exec; prctl, getppid and _exit are async-signal-safe.
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGTERM as libc::c_ulong,
                    0,
                    0,
                    0,
                );
                // The runner may have died before the death signal was set up.
                if libc::getppid() != parent {
                    _exit(1);
                }
                Ok(())
            });
        }
    }
}
