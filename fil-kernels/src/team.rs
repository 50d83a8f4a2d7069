//! A team of worker threads that spin between short parallel regions, for work that meets many
//! times a second (one region per training step's forward pass, backward pass, ...).
//!
//! rayon's idle workers sleep after a few dozen rounds without work, and on a virtual machine
//! waking one costs hundreds of microseconds (measured here: median about 200 µs, p90 about
//! 700 µs, against under 1 µs for a spinning thread), paid at both ends of every join. A team
//! worker instead spins (yielding to other runnable threads) for [`SPIN`] after each region and
//! only then parks, so back-to-back regions start and end at once, and an idle process burns no
//! CPU for long.
//!
//! [`for_each`] runs `f(0), .., f(tasks - 1)` with task `i` on team member `i` (the caller is
//! member 0); the caller returns once every task is done. Only one region runs at a time: a
//! call made while another runs (from another thread, or from inside a task) runs on rayon
//! instead, with the same results.

use std::cell::UnsafeCell;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::Thread;
use std::time::{Duration, Instant};

use rayon::prelude::*;

/// How long a worker spins for the next region before it parks.
const SPIN: Duration = Duration::from_millis(2);

/// The task a worker runs: `f(index)`. The lifetime is erased; [`for_each`] waits for every
/// worker to finish with it before the closure goes out of scope.
#[derive(Clone, Copy)]
struct Job {
    f: *const (dyn Fn(usize) + Sync),
}

/// One worker's mailbox.
struct Worker {
    /// Bumped by the caller to hand over a new job.
    epoch: AtomicU64,
    /// The job of the current epoch (written before `epoch` is bumped, read after).
    job: UnsafeCell<Option<(Job, usize)>>,
    /// The last epoch this worker finished.
    done: AtomicU64,
    /// Whether the task panicked (the payload is dropped; the caller panics in its place).
    panicked: AtomicBool,
    /// Set while parked (or about to park).
    sleeping: AtomicBool,
    thread: OnceLock<Thread>,
}

// SAFETY: `job` is written only by the region's caller while the worker is not reading it (before
// the epoch it belongs to is published, after the worker reported it done), and read only by
// the worker between those two points; the job's closure is `Sync`.
unsafe impl Sync for Worker {}
unsafe impl Send for Worker {}

/// The process-wide team.
struct Team {
    /// Workers 1.. (the caller of a region is member 0).
    workers: Mutex<Vec<Arc<Worker>>>,
    /// Held while a region runs.
    busy: AtomicBool,
}

fn team() -> &'static Team {
    static TEAM: OnceLock<Team> = OnceLock::new();
    TEAM.get_or_init(|| Team {
        workers: Mutex::new(Vec::new()),
        busy: AtomicBool::new(false),
    })
}

/// A worker's loop: wait for a new epoch (spinning for [`SPIN`], then parked), run its task,
/// report it done.
fn work(w: Arc<Worker>) {
    let mut seen = 0u64;
    loop {
        let mut since = Instant::now();
        let mut spins = 0u32;
        let epoch = loop {
            let e = w.epoch.load(Ordering::Acquire);
            if e != seen {
                break e;
            }
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(64) {
                // Let other runnable threads of this CPU go first.
                std::thread::yield_now();
                if since.elapsed() > SPIN {
                    w.sleeping.store(true, Ordering::SeqCst);
                    if w.epoch.load(Ordering::SeqCst) == seen {
                        std::thread::park();
                    }
                    w.sleeping.store(false, Ordering::SeqCst);
                    since = Instant::now();
                }
            } else {
                std::hint::spin_loop();
            }
        };
        seen = epoch;
        // SAFETY: the caller wrote the job before publishing `epoch` (Acquire above) and does
        // not touch it until `done` says this epoch is finished.
        if let Some((job, index)) = unsafe { *w.job.get() } {
            // SAFETY: the closure lives until the caller has seen `done == epoch`.
            let f = unsafe { &*job.f };
            if catch_unwind(AssertUnwindSafe(|| f(index))).is_err() {
                w.panicked.store(true, Ordering::Relaxed);
            }
        }
        w.done.store(epoch, Ordering::Release);
    }
}

/// At least `n` workers, started on first use.
fn workers(t: &Team, n: usize) -> Vec<Arc<Worker>> {
    let mut ws = t.workers.lock().unwrap_or_else(|e| e.into_inner());
    while ws.len() < n {
        let w = Arc::new(Worker {
            epoch: AtomicU64::new(0),
            job: UnsafeCell::new(None),
            done: AtomicU64::new(0),
            panicked: AtomicBool::new(false),
            sleeping: AtomicBool::new(false),
            thread: OnceLock::new(),
        });
        let mine = w.clone();
        let spawned = std::thread::Builder::new()
            .name(format!("fil-team-{}", ws.len() + 1))
            .spawn(move || work(mine));
        match spawned {
            Ok(h) => {
                let _ = w.thread.set(h.thread().clone());
                ws.push(w);
            }
            // No more threads: the region runs its remaining tasks on the caller.
            Err(_) => break,
        }
    }
    ws.iter().take(n).cloned().collect()
}

/// Releases the team when dropped (also when a task panics).
struct Busy(&'static Team);

impl Drop for Busy {
    fn drop(&mut self) {
        self.0.busy.store(false, Ordering::Release);
    }
}

/// Runs `f(0), .., f(tasks - 1)`, each task on its own thread of the team (task 0 on the caller),
/// and returns when all are done. Panics if a task panicked.
pub fn for_each(tasks: usize, f: &(dyn Fn(usize) + Sync)) {
    if tasks <= 1 {
        (0..tasks).for_each(f);
        return;
    }
    let t = team();
    if t.busy
        .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
        .is_err()
    {
        (0..tasks).into_par_iter().for_each(f);
        return;
    }
    let _busy = Busy(t);
    let ws = workers(t, tasks - 1);
    // SAFETY: only the lifetime is erased; every worker is done with `f` before this returns
    // (the wait below runs even when the caller's own task panics).
    let job = Job {
        f: unsafe {
            std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), *const (dyn Fn(usize) + Sync)>(
                f as *const _,
            )
        },
    };
    let mut epochs = Vec::with_capacity(ws.len());
    for (i, w) in ws.iter().enumerate() {
        let epoch = w.done.load(Ordering::Acquire) + 1;
        // SAFETY: the worker finished its previous epoch (`done`), so it does not read `job`.
        unsafe { *w.job.get() = Some((job, i + 1)) };
        w.epoch.store(epoch, Ordering::SeqCst);
        if w.sleeping.load(Ordering::SeqCst) {
            if let Some(th) = w.thread.get() {
                th.unpark();
            }
        }
        epochs.push(epoch);
    }
    // Tasks the team had no thread for run here, after the caller's own.
    let mine = catch_unwind(AssertUnwindSafe(|| {
        f(0);
        (ws.len() + 1..tasks).for_each(f);
    }));
    let mut spins = 0u32;
    let mut panicked = false;
    for (w, &epoch) in ws.iter().zip(&epochs) {
        while w.done.load(Ordering::Acquire) != epoch {
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(64) {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        // SAFETY: the worker is done with this epoch's job.
        unsafe { *w.job.get() = None };
        panicked |= w.panicked.swap(false, Ordering::Relaxed);
    }
    if let Err(payload) = mine {
        resume_unwind(payload);
    }
    assert!(!panicked, "a team task panicked");
}

/// [`for_each`] collecting `f(i)` in task order.
pub fn map<T: Send>(tasks: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let slots: Vec<Mutex<Option<T>>> = (0..tasks).map(|_| Mutex::new(None)).collect();
    for_each(tasks, &|i| {
        let v = f(i);
        *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(v);
    });
    slots
        .into_iter()
        .map(|s| {
            s.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every task ran")
        })
        .collect()
}

/// [`map`] over owned parts (e.g. disjoint `&mut` slices of one buffer): task `i` gets
/// `parts[i]`.
pub fn map_parts<P: Send, T: Send>(parts: Vec<P>, f: impl Fn(P) -> T + Sync) -> Vec<T> {
    let slots: Vec<Mutex<Option<P>>> = parts.into_iter().map(|p| Mutex::new(Some(p))).collect();
    map(slots.len(), |i| {
        let part = slots[i]
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
            .expect("each part is taken by its own task");
        f(part)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_runs_once_in_order_of_results() {
        for tasks in [0, 1, 2, 3, 7] {
            let out = map(tasks, |i| i * 10);
            assert_eq!(out, (0..tasks).map(|i| i * 10).collect::<Vec<_>>());
        }
        // Many regions back to back, with borrowed data.
        let data: Vec<u64> = (0..1000).collect();
        for round in 0..200u64 {
            let sums = map(2, |i| {
                data[i * 500..(i + 1) * 500].iter().sum::<u64>() + round
            });
            assert_eq!(sums[0] + sums[1], 499_500 + 2 * round);
        }
    }

    #[test]
    fn parts_are_handed_to_their_tasks() {
        let mut buf = vec![0u32; 10];
        let (a, b) = buf.split_at_mut(4);
        let lens = map_parts(vec![a, b], |part| {
            part.iter_mut().for_each(|v| *v += 1);
            part.len()
        });
        assert_eq!(lens, vec![4, 6]);
        assert_eq!(buf, vec![1; 10]);
    }

    #[test]
    fn nested_and_concurrent_regions_fall_back() {
        let out = map(2, |i| map(3, move |j| i * 3 + j));
        assert_eq!(out, vec![vec![0, 1, 2], vec![3, 4, 5]]);
        let outs: Vec<Vec<usize>> = (0..4)
            .into_par_iter()
            .map(|k| map(2, move |i| k + i))
            .collect();
        assert_eq!(outs, (0..4).map(|k| vec![k, k + 1]).collect::<Vec<_>>());
    }

    #[test]
    fn a_panicking_task_panics_the_caller_and_the_team_recovers() {
        for bad in [0, 1] {
            let r = catch_unwind(|| map(2, |i| assert_ne!(i, bad, "task {i} fails")));
            assert!(r.is_err());
        }
        assert_eq!(map(2, |i| i + 1), vec![1, 2]);
    }

    #[test]
    fn parked_workers_wake_up() {
        assert_eq!(map(2, |i| i), vec![0, 1]);
        std::thread::sleep(SPIN * 3);
        assert_eq!(map(2, |i| i), vec![0, 1]);
    }
}
