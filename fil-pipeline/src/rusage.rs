//! A child's exit and peak memory, measured by the kernel: `fil bench memory`'s stages and the Ray
//! workers' stages (`fil stage exec`) are waited for with `wait4`, whose `ru_maxrss` covers the child
//! and every descendant it waited for.

use crate::error::{Context, Result};

/// Waits for `child`: (exit code, or 128 + the signal that killed it; peak RSS in bytes of the
/// child and of the descendants it waited for).
#[cfg(unix)]
pub fn wait_rusage(child: &mut std::process::Child) -> Result<(i32, u64)> {
    let pid = libc::pid_t::try_from(child.id()).context("process id out of range")?;
    let mut status: libc::c_int = 0;
    // SAFETY: an all-zero rusage is a valid value of the plain C struct.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: `status` and `usage` are valid for writes for the duration of the call; `pid`
        // is our own child, not yet waited for (std's Child is never waited on).
        let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
        if r == pid {
            break;
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e).context("wait4");
        }
    }
    let code = if libc::WIFEXITED(status) {
        libc::WEXITSTATUS(status)
    } else if libc::WIFSIGNALED(status) {
        128 + libc::WTERMSIG(status)
    } else {
        -1
    };
    // Linux reports ru_maxrss in KiB.
    let peak = u64::try_from(usage.ru_maxrss).unwrap_or(0) * 1024;
    Ok((code, peak))
}

#[cfg(not(unix))]
pub fn wait_rusage(child: &mut std::process::Child) -> Result<(i32, u64)> {
    let status = child.wait().context("waiting for the stage")?;
    Ok((status.code().unwrap_or(-1), 0))
}
