//! Large request decodes (multi-megapixel PNG/JPEG frames) on a few dedicated threads at
//! background CPU priority (nice 10), so that a flood of huge images takes at most those
//! threads, and under contention yields the cores to the model thread and the IO threads.
//! Small decodes (model-size frames) do not come here: they run at once on tokio's blocking
//! pool and never wait behind a large one.

use std::sync::{Arc, Mutex, mpsc};
use tokio::sync::oneshot;

type Task = Box<dyn FnOnce() + Send>;

/// The pool; cloning shares it. Its threads end when the last handle is dropped.
#[derive(Clone)]
pub struct LargeDecoders {
    tasks: mpsc::Sender<Task>,
    threads: usize,
}

/// The CPU niceness of the decoding threads (0 = normal, 19 = lowest).
pub const NICENESS: i32 = 10;

/// The pool has stopped (its threads could not start or have died).
#[derive(Debug, thiserror::Error)]
#[error("the large-image decoders have stopped")]
pub struct Stopped;

impl LargeDecoders {
    /// Starts `threads` (at least 1) decoding threads.
    pub fn start(threads: usize) -> crate::Result<Self> {
        let (tasks, queue) = mpsc::channel::<Task>();
        let queue = Arc::new(Mutex::new(queue));
        let threads = threads.max(1);
        for k in 0..threads {
            let queue = Arc::clone(&queue);
            std::thread::Builder::new()
                .name(format!("lps-decode-{k}"))
                .spawn(move || {
                    lower_priority();
                    loop {
                        let task = match queue.lock() {
                            Ok(queue) => queue.recv(),
                            Err(_) => return,
                        };
                        match task {
                            Ok(task) => task(),
                            Err(_) => return,
                        }
                    }
                })
                .map_err(|e| {
                    crate::Error::internal("image decoders", format!("cannot start a thread: {e}"))
                })?;
        }
        Ok(Self { tasks, threads })
    }

    /// Number of decoding threads.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Runs `work` on a decoding thread and waits for its result. If the caller stops waiting
    /// (its request was cancelled), the work still finishes and its result is dropped.
    pub async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, Stopped> {
        let (done, result) = oneshot::channel();
        self.tasks
            .send(Box::new(move || {
                let _ = done.send(work());
            }))
            .map_err(|_| Stopped)?;
        result.await.map_err(|_| Stopped)
    }
}

/// Lowers the calling thread's CPU priority to [`NICENESS`] (Linux: niceness is per thread).
/// Failing to do so is harmless (the thread runs at normal priority) and logged.
fn lower_priority() {
    // SAFETY: gettid and setpriority take no pointers; they act on the calling thread only.
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, NICENESS)
    };
    if rc != 0 {
        tracing::warn!(
            error = %std::io::Error::last_os_error(),
            "could not lower a decoding thread's priority"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn work_runs_on_a_niced_decoding_thread() {
        let decoders = LargeDecoders::start(2).expect("start");
        let (name, nice) = decoders
            .run(|| {
                // SAFETY: getpriority takes no pointers.
                let nice = unsafe {
                    let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
                    libc::getpriority(libc::PRIO_PROCESS, tid)
                };
                (std::thread::current().name().map(str::to_string), nice)
            })
            .await
            .expect("ran");
        assert!(name.is_some_and(|n| n.starts_with("lps-decode-")));
        assert!(nice >= NICENESS, "niceness {nice}");
        assert_eq!(decoders.threads(), 2);
    }
}
