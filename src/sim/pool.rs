//! `EnvPool`: N worker threads, each owning an `Env` (and its GL context, created on that thread).
//! Jobs are closures run on a worker's environment; `map_streaming` schedules them dynamically
//! (the next job goes to whichever worker is free) and hands results back as they finish.
//!
//! Failure handling: a job that panics, or that returns `SimError::Diverged`, is reported as a
//! failed job and the worker's environment — physics, renderer and GL context — is torn down and
//! rebuilt from the factory before the worker takes its next job. The pool keeps working; results
//! of finished jobs are never lost.

use super::env::{Env, SimError};
use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::thread::JoinHandle;
use std::time::Duration;

/// Builds a worker's environment, on the worker's thread (argument: worker id).
pub type EnvFactory = Arc<dyn Fn(usize) -> Result<Env, SimError> + Send + Sync>;

type AnyBox = Box<dyn Any + Send>;
type Job = Box<dyn FnOnce(&mut Env) -> Result<AnyBox, SimError> + Send>;

enum Msg {
    Run(usize, Job),
    Stop,
}

/// Why a job produced no result.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum JobError {
    #[error("worker {worker} panicked: {message} (its environment was rebuilt)")]
    Panicked { worker: usize, message: String },
    #[error("worker {worker}: {message} (its environment was rebuilt)")]
    Failed { worker: usize, message: String },
    #[error("worker {worker} could not build its environment: {message}")]
    NoEnv { worker: usize, message: String },
}

struct Done {
    worker: usize,
    job: usize,
    result: Result<AnyBox, JobError>,
}

struct Worker {
    tx: Sender<Msg>,
    handle: Option<JoinHandle<()>>,
}

pub struct EnvPool {
    workers: Vec<Worker>,
    done_rx: Receiver<Done>,
    replaced: Arc<AtomicUsize>,
}

impl EnvPool {
    /// Starts `n` workers; each builds its environment with `factory` on its own thread.
    pub fn new(n: usize, factory: EnvFactory) -> EnvPool {
        let (done_tx, done_rx) = channel::<Done>();
        let replaced = Arc::new(AtomicUsize::new(0));
        let workers = (0..n.max(1))
            .map(|id| {
                let (tx, rx) = channel::<Msg>();
                let done = done_tx.clone();
                let factory = Arc::clone(&factory);
                let replaced = Arc::clone(&replaced);
                let handle = std::thread::Builder::new()
                    .name(format!("env-worker-{id}"))
                    .spawn(move || worker_loop(id, rx, done, factory, replaced))
                    .expect("spawn worker thread");
                Worker { tx, handle: Some(handle) }
            })
            .collect();
        EnvPool { workers, done_rx, replaced }
    }

    pub fn len(&self) -> usize {
        self.workers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.workers.is_empty()
    }

    /// How many times a worker's environment was torn down and rebuilt.
    pub fn replaced(&self) -> usize {
        self.replaced.load(Ordering::SeqCst)
    }

    /// Runs `f(env, item)` for every item, on whichever worker is free. `on_result(index, result)`
    /// is called on the calling thread as each job finishes (in completion order); `on_idle` is
    /// called about every 100 ms while waiting (progress bars).
    pub fn map_streaming<T, R, F>(
        &self,
        items: Vec<T>,
        f: F,
        mut on_result: impl FnMut(usize, Result<R, JobError>),
        mut on_idle: impl FnMut(),
    ) where
        T: Send + 'static,
        R: Send + 'static,
        F: Fn(&mut Env, T) -> Result<R, SimError> + Send + Sync + 'static,
    {
        let f = Arc::new(f);
        let mut queue: std::collections::VecDeque<(usize, T)> = items.into_iter().enumerate().collect();
        let mut busy = vec![false; self.workers.len()];
        let mut in_flight = 0usize;
        let dispatch = |w: usize, busy: &mut Vec<bool>, queue: &mut std::collections::VecDeque<(usize, T)>| {
            if let Some((idx, item)) = queue.pop_front() {
                let f = Arc::clone(&f);
                let job: Job = Box::new(move |env: &mut Env| f(env, item).map(|r| Box::new(r) as AnyBox));
                if self.workers[w].tx.send(Msg::Run(idx, job)).is_ok() {
                    busy[w] = true;
                    return true;
                }
            }
            false
        };
        for w in 0..self.workers.len() {
            if dispatch(w, &mut busy, &mut queue) {
                in_flight += 1;
            }
        }
        while in_flight > 0 {
            match self.done_rx.recv_timeout(Duration::from_millis(100)) {
                Ok(d) => {
                    in_flight -= 1;
                    busy[d.worker] = false;
                    let r = d.result.map(|b| *b.downcast::<R>().expect("job result type"));
                    on_result(d.job, r);
                    if dispatch(d.worker, &mut busy, &mut queue) {
                        in_flight += 1;
                    }
                }
                Err(RecvTimeoutError::Timeout) => on_idle(),
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
    }

    /// Like `map_streaming`, collecting the results in item order.
    pub fn map<T, R, F>(&self, items: Vec<T>, f: F) -> Vec<Result<R, JobError>>
    where
        T: Send + 'static,
        R: Send + 'static,
        F: Fn(&mut Env, T) -> Result<R, SimError> + Send + Sync + 'static,
    {
        let n = items.len();
        let mut out: Vec<Option<Result<R, JobError>>> = (0..n).map(|_| None).collect();
        self.map_streaming(items, f, |i, r| out[i] = Some(r), || {});
        out.into_iter()
            .map(|r| r.unwrap_or_else(|| Err(JobError::NoEnv { worker: 0, message: "pool shut down".into() })))
            .collect()
    }
}

impl Drop for EnvPool {
    fn drop(&mut self) {
        for w in &self.workers {
            let _ = w.tx.send(Msg::Stop);
        }
        for w in &mut self.workers {
            if let Some(h) = w.handle.take() {
                let _ = h.join();
            }
        }
    }
}

fn panic_message(p: &(dyn Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

fn worker_loop(id: usize, rx: Receiver<Msg>, done: Sender<Done>, factory: EnvFactory, replaced: Arc<AtomicUsize>) {
    let mut env = match factory(id) {
        Ok(e) => Some(e),
        Err(e) => {
            eprintln!("env worker {id}: cannot build its environment: {e}");
            None
        }
    };
    while let Ok(Msg::Run(job_idx, job)) = rx.recv() {
        let Some(e) = env.as_mut() else {
            let _ = done.send(Done {
                worker: id,
                job: job_idx,
                result: Err(JobError::NoEnv { worker: id, message: "no environment".into() }),
            });
            continue;
        };
        let outcome = catch_unwind(AssertUnwindSafe(|| job(e)));
        let (result, rebuild) = match outcome {
            Ok(Ok(v)) => (Ok(v), false),
            Ok(Err(err @ SimError::Diverged { .. })) => {
                (Err(JobError::Failed { worker: id, message: err.to_string() }), true)
            }
            Ok(Err(err)) => (Err(JobError::Failed { worker: id, message: err.to_string() }), false),
            Err(p) => (Err(JobError::Panicked { worker: id, message: panic_message(p.as_ref()) }), true),
        };
        if rebuild {
            eprintln!(
                "env worker {id}: {} — rebuilding its environment",
                result.as_ref().err().map(|e| e.to_string()).unwrap_or_default()
            );
            drop(env.take()); // the old env (and its GL context) goes first
            env = factory(id).ok();
            replaced.fetch_add(1, Ordering::SeqCst);
        }
        if done.send(Done { worker: id, job: job_idx, result }).is_err() {
            break;
        }
    }
}
