//! Heavy work off the async runtime: a rayon pool behind a bounded admission queue, with
//! cancellation when the client goes away or its deadline passes.
//!
//! A job is admitted when fewer than `concurrency + queue_length` jobs are running or
//! waiting, else refused at once with `RESOURCE_EXHAUSTED`. Admitted jobs wait for one of
//! `concurrency` slots, then run on the pool; the tokio task only awaits a oneshot channel,
//! so health checks and small RPCs are never blocked. The slot is released by the job itself
//! when it finishes, so a cancelled job keeps its slot until it reaches its next stop check.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

use tokio::sync::{oneshot, Semaphore};

/// Why a compute job gave no result.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ComputeError {
    /// The queue is full.
    #[error(
        "busy: {running} jobs running or queued (compute_concurrency {concurrency}, queue_length {queue_length}); retry later"
    )]
    Busy {
        /// Jobs running or waiting when this one arrived.
        running: usize,
        /// Jobs that run at once.
        concurrency: usize,
        /// Jobs that may wait.
        queue_length: usize,
    },
    /// The client's deadline passed first.
    #[error("the deadline passed before the answer was ready")]
    DeadlineExceeded,
    /// The server is shutting down.
    #[error("the server is shutting down")]
    ShuttingDown,
    /// The request was cancelled before its job started.
    #[error("cancelled before it started")]
    Cancelled,
    /// The job ended without sending a result (it panicked).
    #[error("the compute job ended without a result")]
    Lost,
}

/// Set when the job should stop at its next check.
#[derive(Debug, Clone, Default)]
pub struct CancelFlag(Arc<AtomicBool>);

impl CancelFlag {
    /// Whether the job should stop.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    fn set(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Sets the flag when dropped: the request future was dropped (client cancelled, connection
/// gone, server deadline) before the job finished.
struct CancelOnDrop(CancelFlag, bool);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        if !self.1 {
            self.0.set();
        }
    }
}

/// The compute pool and its queue.
#[derive(Debug)]
pub struct Compute {
    pool: rayon::ThreadPool,
    slots: Arc<Semaphore>,
    admitted: Arc<AtomicUsize>,
    limit: usize,
    concurrency: usize,
    queue_length: usize,
}

/// Decrements the admitted count when the job is over (or never started).
struct Admission(Arc<AtomicUsize>);

impl Drop for Admission {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Compute {
    /// A pool of `threads` threads (0: one per core) running `concurrency` jobs at once with
    /// up to `queue_length` waiting.
    pub fn new(threads: usize, concurrency: usize, queue_length: usize) -> Result<Self, rayon::ThreadPoolBuildError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("grindvis-compute-{i}"))
            .start_handler(|_| lower_priority())
            .build()?;
        Ok(Self {
            pool,
            slots: Arc::new(Semaphore::new(concurrency)),
            admitted: Arc::new(AtomicUsize::new(0)),
            limit: concurrency + queue_length,
            concurrency,
            queue_length,
        })
    }

    /// Runs `f` inside the pool without a slot (background work such as model warm-up).
    pub fn install<T: Send>(&self, f: impl FnOnce() -> T + Send) -> T {
        self.pool.install(f)
    }

    /// Jobs running or waiting.
    pub fn depth(&self) -> usize {
        self.admitted.load(Ordering::Acquire)
    }

    /// Runs `job` on the pool and awaits its result. `deadline` (from the client's
    /// `grpc-timeout`) stops waiting with [`ComputeError::DeadlineExceeded`] and asks the job
    /// to stop.
    pub async fn run<T, F>(&self, deadline: Option<Instant>, job: F) -> Result<T, ComputeError>
    where
        T: Send + 'static,
        F: FnOnce(&CancelFlag) -> T + Send + 'static,
    {
        let before = self.admitted.fetch_add(1, Ordering::AcqRel);
        let admission = Admission(Arc::clone(&self.admitted));
        if before >= self.limit {
            return Err(ComputeError::Busy {
                running: before,
                concurrency: self.concurrency,
                queue_length: self.queue_length,
            });
        }
        let wait = Arc::clone(&self.slots).acquire_owned();
        let permit = match deadline {
            Some(d) => tokio::time::timeout_at(d.into(), wait).await.map_err(|_| ComputeError::DeadlineExceeded)?,
            None => wait.await,
        }
        .map_err(|_| ComputeError::ShuttingDown)?;
        let flag = CancelFlag::default();
        let mut guard = CancelOnDrop(flag.clone(), false);
        let (tx, rx) = oneshot::channel();
        let job_flag = flag.clone();
        self.pool.spawn(move || {
            let _permit = permit;
            let _admission = admission;
            let out = if job_flag.is_set() {
                None
            } else {
                // A panic in a job (a bug, here or in a dependency, reached by some input) must
                // not abort the process: a panic on a rayon pool without a handler does. It is
                // logged and the caller gets `Lost` (INTERNAL).
                match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(&job_flag))) {
                    Ok(v) => Some(v),
                    Err(panic) => {
                        let what = panic
                            .downcast_ref::<&str>()
                            .map(|s| (*s).to_string())
                            .or_else(|| panic.downcast_ref::<String>().cloned())
                            .unwrap_or_default();
                        tracing::error!(panic = %what, "a compute job panicked; its request gets INTERNAL");
                        return;
                    }
                }
            };
            let _ = tx.send(out);
        });
        let result = match deadline {
            Some(d) => match tokio::time::timeout_at(d.into(), rx).await {
                Ok(r) => r,
                Err(_) => {
                    flag.set();
                    guard.1 = true;
                    return Err(ComputeError::DeadlineExceeded);
                }
            },
            None => rx.await,
        };
        guard.1 = true;
        match result {
            Ok(Some(v)) => Ok(v),
            Ok(None) => Err(ComputeError::Cancelled),
            Err(_) => Err(ComputeError::Lost),
        }
    }
}

/// When a request's headers arrived (set by [`ArrivalLayer`] before the body is decoded).
#[derive(Debug, Clone, Copy)]
pub struct ArrivedAt(pub Instant);

/// Stamps every request with [`ArrivedAt`], so deadlines count from arrival as the
/// transport's own timer does, not from when the decoded message reached the handler.
#[derive(Debug, Clone, Copy, Default)]
pub struct ArrivalLayer;

impl<S> tower::Layer<S> for ArrivalLayer {
    type Service = Arrival<S>;
    fn layer(&self, inner: S) -> Arrival<S> {
        Arrival(inner)
    }
}

/// The service [`ArrivalLayer`] wraps. It also enforces the client's deadline from arrival,
/// answering `DEADLINE_EXCEEDED` (the transport's own timer would answer `CANCELLED`), and
/// dropping the handler, which asks any compute job to stop.
#[derive(Debug, Clone)]
pub struct Arrival<S>(S);

/// The boxed future the tower layers ([`ArrivalLayer`], `auth::AuthLayer`) answer with.
pub(crate) type BoxFuture<T> = std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send>>;

impl<S, B> tonic::codegen::Service<tonic::codegen::http::Request<B>> for Arrival<S>
where
    S: tonic::codegen::Service<
        tonic::codegen::http::Request<B>,
        Response = tonic::codegen::http::Response<tonic::body::Body>,
    >,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<Result<S::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut std::task::Context<'_>) -> std::task::Poll<Result<(), Self::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, mut req: tonic::codegen::http::Request<B>) -> Self::Future {
        let now = Instant::now();
        req.extensions_mut().insert(ArrivedAt(now));
        let meta = tonic::metadata::MetadataMap::from_headers(req.headers().clone());
        let deadline = timeout_of(&meta).and_then(|d| now.checked_add(d.saturating_sub(margin(d))));
        let fut = self.0.call(req);
        Box::pin(async move {
            match deadline {
                Some(d) => {
                    match tokio::time::timeout_at(d.into(), fut).await {
                        Ok(r) => r,
                        Err(_) => Ok(tonic::Status::from(crate::error::RpcError::from(ComputeError::DeadlineExceeded))
                            .into_http()),
                    }
                }
                None => fut.await,
            }
        })
    }
}

/// How much earlier than the client's deadline the server gives up: 10 %, at most 25 ms —
/// enough for the answer to beat the client's own timer on a loaded machine (tonic clients
/// report their own expiry as CANCELLED).
fn margin(d: std::time::Duration) -> std::time::Duration {
    (d / 10).min(std::time::Duration::from_millis(25))
}

/// Compute threads run at a lower scheduling priority (nice +10) than the runtime threads,
/// so health checks and small RPCs preempt a Detect instead of queueing behind it when the
/// cores are busy. Linux applies `setpriority` to the calling thread.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority has no memory-safety preconditions; failure only leaves the
    // priority unchanged.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, 10);
    }
}

/// The deadline of a request: its `grpc-timeout` counted from arrival.
pub fn deadline<T>(req: &tonic::Request<T>) -> Option<Instant> {
    let arrived = req.extensions().get::<ArrivedAt>().map_or_else(Instant::now, |a| a.0);
    timeout_of(req.metadata()).and_then(|d| arrived.checked_add(d.saturating_sub(margin(d))))
}

/// The timeout a client asked for in its `grpc-timeout` header (`<digits><H|M|S|m|u|n>`).
pub fn timeout_of(meta: &tonic::metadata::MetadataMap) -> Option<std::time::Duration> {
    let v = meta.get("grpc-timeout")?.to_str().ok()?;
    let (num, unit) = v.split_at(v.len().checked_sub(1)?);
    let n: u64 = num.parse().ok()?;
    let d = match unit {
        "H" => std::time::Duration::from_secs(n.saturating_mul(3600)),
        "M" => std::time::Duration::from_secs(n.saturating_mul(60)),
        "S" => std::time::Duration::from_secs(n),
        "m" => std::time::Duration::from_millis(n),
        "u" => std::time::Duration::from_micros(n),
        "n" => std::time::Duration::from_nanos(n),
        _ => return None,
    };
    Some(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn queue_overflow_deadlines_and_cancellation() {
        let c = Arc::new(Compute::new(2, 1, 1).unwrap());
        let stopped = Arc::new(AtomicBool::new(false));
        // One running (loops until cancelled), one queued, the third refused.
        let s2 = Arc::clone(&stopped);
        let c1 = Arc::clone(&c);
        let running = tokio::spawn(async move {
            c1.run(Some(Instant::now() + Duration::from_millis(300)), move |flag| {
                while !flag.is_set() {
                    std::thread::sleep(Duration::from_millis(5));
                }
                s2.store(true, Ordering::SeqCst);
            })
            .await
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
        let c2 = Arc::clone(&c);
        let queued = tokio::spawn(async move { c2.run(None, |_| 42).await });
        tokio::time::sleep(Duration::from_millis(20)).await;
        let refused = c.run(None, |_| 0).await.unwrap_err();
        assert_eq!(refused, ComputeError::Busy { running: 2, concurrency: 1, queue_length: 1 });
        let r = running.await.unwrap().unwrap_err();
        assert_eq!(r, ComputeError::DeadlineExceeded);
        assert_eq!(queued.await.unwrap().unwrap(), 42);
        assert!(stopped.load(Ordering::SeqCst), "the deadline asked the job to stop");
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert_eq!(c.depth(), 0);
    }

    /// A job that panics answers `Lost` (INTERNAL), frees its slot, and the pool goes on.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_panicking_job_is_an_error_not_an_abort() {
        let c = Compute::new(2, 1, 1).unwrap();
        let r: Result<u32, _> = c.run(None, |_| panic!("a bug reached by some input")).await;
        assert_eq!(r.unwrap_err(), ComputeError::Lost);
        assert_eq!(c.depth(), 0);
        assert_eq!(c.run(None, |_| 7).await.unwrap(), 7);
    }

    #[test]
    fn grpc_timeout_header() {
        let mut m = tonic::metadata::MetadataMap::new();
        m.insert("grpc-timeout", "1500m".parse().unwrap());
        assert_eq!(timeout_of(&m), Some(Duration::from_millis(1500)));
        let mut req = tonic::Request::new(());
        *req.metadata_mut() = m.clone();
        let left = deadline(&req).unwrap().duration_since(Instant::now());
        assert!(left <= Duration::from_millis(1500) && left > Duration::from_millis(1400), "{left:?}");
        m.insert("grpc-timeout", "x".parse().unwrap());
        assert!(timeout_of(&m).is_none());
    }
}
