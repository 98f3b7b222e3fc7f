//! The worker threads of conversion work off the frame (the settle and depth jobs of
//! [`super::settle_job`]): long-lived, at the lowest scheduling priority, each with a rayon
//! pool of its own (the frame loop's pool is never handed their tasks).
//!
//! A job goes to an idle worker with a pool of the size it asks for, or to a new one; a worker
//! that finishes a job waits for the next. The workers live as long as the process, so their
//! number is the most jobs that ran at once, and a long run starts no thread per patch. (A
//! thread at the idle policy that is told to end only ends when a core is idle: on a busy
//! machine, threads started per job piled up with their memory.)

use std::panic::AssertUnwindSafe;
use std::sync::mpsc::{Sender, channel};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

/// A job as a worker runs it: it calls the given function (the worker is idle again) before
/// it hands its result over.
type Job = Box<dyn FnOnce(&dyn Fn()) + Send>;

/// A worker waiting for a job.
struct Idle {
    /// Threads of its rayon pool.
    threads: usize,
    /// Where its jobs go.
    jobs: Sender<Job>,
}

/// The idle workers of the process.
static IDLE: Mutex<Vec<Idle>> = Mutex::new(Vec::new());

/// Workers started so far (their thread names count them).
static STARTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

fn idle() -> MutexGuard<'static, Vec<Idle>> {
    IDLE.lock().unwrap_or_else(|e| e.into_inner())
}

/// A job's result once its worker hands it over: `Err` with the panic's payload where the job
/// panicked.
type Outcome<T> = std::thread::Result<Result<T, String>>;

struct Slot<T> {
    result: Mutex<Option<Outcome<T>>>,
    ready: Condvar,
}

/// A job on a worker: its result, once there.
pub(super) struct WorkerHandle<T> {
    slot: Arc<Slot<T>>,
}

impl<T> std::fmt::Debug for WorkerHandle<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerHandle")
            .field("finished", &self.is_finished())
            .finish()
    }
}

impl<T> WorkerHandle<T> {
    /// Whether the result is there (taking it will not block).
    pub(super) fn is_finished(&self) -> bool {
        self.slot
            .result
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .is_some()
    }

    /// The result (blocks until it is there); a panic of the job is an error naming the work.
    pub(super) fn join(self, name: &str) -> Result<T, String> {
        let mut r = self.slot.result.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(outcome) = r.take() {
                return outcome.unwrap_or_else(|payload| {
                    Err(format!(
                        "{name} thread panicked: {}",
                        panic_message(payload.as_ref())
                    ))
                });
            }
            r = self.slot.ready.wait(r).unwrap_or_else(|e| e.into_inner());
        }
    }
}

/// Runs `work(input)` on a worker with a rayon pool of `threads` (at least one), idle or new,
/// at the lowest scheduling priority. Where no idle worker fits and no thread can be started,
/// `input` comes back unused.
pub(super) fn spawn_worker<I: Send + 'static, T: Send + 'static>(
    name: &'static str,
    threads: usize,
    input: I,
    work: impl FnOnce(I) -> Result<T, String> + Send + 'static,
) -> Result<WorkerHandle<T>, I> {
    let threads = threads.max(1);
    let found = {
        let mut v = idle();
        v.iter()
            .position(|w| w.threads == threads)
            .map(|k| v.swap_remove(k))
    };
    let jobs = match found {
        Some(w) => w.jobs,
        None => match start(threads) {
            Ok(jobs) => jobs,
            Err(_) => return Err(input),
        },
    };
    let slot = Arc::new(Slot {
        result: Mutex::new(None),
        ready: Condvar::new(),
    });
    let put = |slot: &Slot<T>, outcome: Outcome<T>| {
        *slot.result.lock().unwrap_or_else(|e| e.into_inner()) = Some(outcome);
        slot.ready.notify_all();
    };
    let job_slot = Arc::clone(&slot);
    let job: Job = Box::new(move |now_idle: &dyn Fn()| {
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| work(input)));
        now_idle();
        put(&job_slot, outcome);
    });
    if jobs.send(job).is_err() {
        // A worker only ends where its pool could not start, before it is ever idle.
        put(&slot, Ok(Err(format!("{name} thread: its worker is gone"))));
    }
    Ok(WorkerHandle { slot })
}

/// The message a worker thread panicked with (`"no message"` where it gave none).
pub(super) fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".into())
}

/// Starts a worker with a rayon pool of `threads`; its job queue, or why it could not start.
fn start(threads: usize) -> Result<Sender<Job>, String> {
    let n = STARTED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let (jobs, queue) = channel::<Job>();
    let (ready_tx, ready) = channel::<Result<(), String>>();
    let own = jobs.clone();
    std::thread::Builder::new()
        .name(format!("granterra-worker-{n}"))
        .spawn(move || {
            lower_thread_priority();
            let built = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(move |k| format!("granterra-worker-{n}-{k}"))
                .start_handler(|_| lower_thread_priority())
                .build();
            let pool = match built {
                Ok(p) => p,
                Err(e) => {
                    let _ = ready_tx.send(Err(format!("cannot start its workers: {e}")));
                    return;
                }
            };
            let _ = ready_tx.send(Ok(()));
            let now_idle = || {
                idle().push(Idle {
                    threads,
                    jobs: own.clone(),
                })
            };
            // It holds its own queue's sender, so it waits for jobs as long as the process
            // lives.
            while let Ok(job) = queue.recv() {
                pool.install(|| job(&now_idle));
            }
        })
        .map_err(|e| e.to_string())?;
    ready
        .recv()
        .map_err(|_| "the worker ended before its pool started".to_owned())??;
    Ok(jobs)
}

/// Lowers the calling thread's scheduling priority to the lowest on Linux: the idle policy
/// (`SCHED_IDLE`: it runs only on a core no other thread wants, and a waking thread of the
/// frame loop or the GPU driver takes the core back at once), and nice 19 where the policy
/// is refused. A worker then takes the cores' idle time and yields them to the frame loop;
/// elsewhere nothing.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
fn lower_thread_priority() {
    // SAFETY: `gettid`, `setpriority` and `sched_setscheduler` take plain integers and a
    // pointer to a live `sched_param` on our stack, which they only read; on Linux
    // `PRIO_PROCESS` with a thread id, and `sched_setscheduler` with 0, name the calling
    // thread only. A refusal leaves the priority as it was, which is harmless.
    unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19);
        let param = libc::sched_param { sched_priority: 0 };
        libc::sched_setscheduler(0, libc::SCHED_IDLE, &param);
    }
}

/// Lowers the calling thread's scheduling priority (nothing outside Linux).
#[cfg(not(target_os = "linux"))]
fn lower_thread_priority() {}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Barrier;

    /// The nice value of the calling thread, from /proc (Linux).
    #[cfg(target_os = "linux")]
    fn thread_nice() -> i64 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        // Fields after the command's closing parenthesis: state is field 3, nice field 19.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        rest.split_whitespace().nth(16).unwrap().parse().unwrap()
    }

    /// The scheduling policy of the calling thread, from /proc (Linux; field 41).
    #[cfg(target_os = "linux")]
    fn thread_policy() -> i64 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        rest.split_whitespace().nth(38).unwrap().parse().unwrap()
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_worker_runs_at_the_lowest_priority_and_the_caller_keeps_its_own() {
        let before = (thread_nice(), thread_policy());
        // A pool size no other test asks for: a worker of this test's own.
        let job = spawn_worker("test", 5, (), |()| {
            let inner = rayon::join(|| (thread_nice(), thread_policy()), || ()).0;
            Ok(((thread_nice(), thread_policy()), inner))
        })
        .unwrap();
        let (outer, inner) = job.join("test").unwrap();
        let idle = (19, i64::from(libc::SCHED_IDLE));
        assert_eq!(outer, idle, "the worker's pool thread");
        assert_eq!(inner, idle, "a task of its pool");
        assert_eq!(
            (thread_nice(), thread_policy()),
            before,
            "the calling thread is untouched"
        );
    }

    #[test]
    fn jobs_in_turn_reuse_one_worker_and_a_panic_is_an_error() {
        let threads = 3;
        // The worker of the calling pool thread: its name without the thread's index.
        let name = || {
            std::thread::current()
                .name()
                .and_then(|n| n.rsplit_once('-'))
                .map(|(worker, _)| worker.to_owned())
        };
        let first = spawn_worker("test", threads, (), move |()| Ok(name()))
            .unwrap()
            .join("test")
            .unwrap();
        let panicked = spawn_worker("test", threads, (), |()| -> Result<(), String> {
            panic!("boom")
        })
        .unwrap()
        .join("test");
        let after = spawn_worker("test", threads, (), move |()| Ok(name()))
            .unwrap()
            .join("test")
            .unwrap();
        assert!(
            first
                .as_deref()
                .is_some_and(|n| n.starts_with("granterra-worker-"))
        );
        assert_eq!(first, after, "the second job ran on the first job's worker");
        assert_eq!(panicked, Err("test thread panicked: boom".to_owned()));
    }

    #[test]
    fn jobs_that_wait_for_each_other_run_at_once() {
        // Two jobs of the same pool size that each wait for the other: they must be on two
        // workers, or neither ends.
        let barrier = Arc::new(Barrier::new(2));
        let (a, b) = (Arc::clone(&barrier), Arc::clone(&barrier));
        let ja = spawn_worker("test", 2, (), move |()| Ok(a.wait().is_leader())).unwrap();
        let jb = spawn_worker("test", 2, (), move |()| Ok(b.wait().is_leader())).unwrap();
        let (la, lb) = (ja.join("test").unwrap(), jb.join("test").unwrap());
        assert!(la != lb, "one of the two leads the barrier");
    }

    #[test]
    fn a_handle_says_whether_its_result_is_there() {
        let gate = Arc::new(Barrier::new(2));
        let g = Arc::clone(&gate);
        let job = spawn_worker("test", 4, (), move |()| {
            g.wait();
            Ok(7)
        })
        .unwrap();
        assert!(!job.is_finished(), "the job waits at the gate");
        gate.wait();
        while !job.is_finished() {
            std::thread::yield_now();
        }
        assert_eq!(job.join("test"), Ok(7));
    }
}
