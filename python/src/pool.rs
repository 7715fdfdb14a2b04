//! The vector env's threads. Each worker owns a chunk of the envs and, between two steps,
//! spins for a moment before it sleeps: a Python loop calls `step` every few microseconds, and
//! waking a sleeping thread (rayon's way) cost about as much as the env step itself, so two
//! copies ran barely faster than one. The caller's thread steps the first chunk itself.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an idle worker spins before it sleeps.
const SPIN: Duration = Duration::from_micros(300);

/// Work on one chunk: `run(chunk)` for every chunk of a job, in parallel.
pub trait Chunk: Send + 'static {
    fn run(&mut self);
}

/// Runs a chunk, so that a panic in it (a defect) is reported by `Pool::run` rather than
/// leaving the caller waiting for a worker that died.
fn run_guarded<C: Chunk>(chunk: &Mutex<C>) -> bool {
    let mut c = chunk.lock().unwrap_or_else(|e| e.into_inner());
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| c.run())).is_ok()
}

struct Shared<C> {
    chunks: Vec<Mutex<C>>,
    generation: AtomicU64,
    done: AtomicUsize,
    failed: AtomicBool,
    stop: AtomicBool,
    sleep: Mutex<()>,
    wake: Condvar,
}

pub struct Pool<C: Chunk> {
    shared: Arc<Shared<C>>,
    workers: Vec<JoinHandle<()>>,
}

impl<C: Chunk> Pool<C> {
    /// One thread per chunk after the first, which the caller runs.
    pub fn new(chunks: Vec<C>) -> Pool<C> {
        let shared = Arc::new(Shared {
            chunks: chunks.into_iter().map(Mutex::new).collect(),
            generation: AtomicU64::new(0),
            done: AtomicUsize::new(0),
            failed: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            sleep: Mutex::new(()),
            wake: Condvar::new(),
        });
        let workers = (1..shared.chunks.len())
            .map(|i| {
                let shared = Arc::clone(&shared);
                std::thread::spawn(move || work(&shared, i))
            })
            .collect();
        Pool { shared, workers }
    }

    /// The chunks, to set up a job or read its results (no job runs meanwhile).
    pub fn chunks(&self) -> impl Iterator<Item = std::sync::MutexGuard<'_, C>> {
        self.shared.chunks.iter().map(|c| c.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// Runs every chunk, the first on this thread, and returns once all are done; false when
    /// one panicked.
    pub fn run(&self) -> bool {
        let s = &self.shared;
        s.done.store(0, Ordering::Relaxed);
        s.generation.fetch_add(1, Ordering::Release);
        {
            let _guard = s.sleep.lock().unwrap_or_else(|e| e.into_inner());
            s.wake.notify_all();
        }
        let first = run_guarded(&s.chunks[0]);
        while s.done.load(Ordering::Acquire) < self.workers.len() {
            std::hint::spin_loop();
        }
        first && !s.failed.swap(false, Ordering::AcqRel)
    }
}

fn work<C: Chunk>(s: &Shared<C>, index: usize) {
    let mut seen = 0;
    loop {
        let since = Instant::now();
        let mut spins = 0u32;
        loop {
            if s.stop.load(Ordering::Acquire) {
                return;
            }
            let g = s.generation.load(Ordering::Acquire);
            if g != seen {
                seen = g;
                break;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(64) || since.elapsed() < SPIN {
                std::hint::spin_loop();
                continue;
            }
            // Asleep until the next job: the generation is re-read under the lock that `run`
            // takes to notify, so no wake-up is lost.
            let guard = s.sleep.lock().unwrap_or_else(|e| e.into_inner());
            if s.generation.load(Ordering::Acquire) == seen && !s.stop.load(Ordering::Acquire) {
                let _unused = s.wake.wait_timeout(guard, Duration::from_millis(100));
            }
        }
        if !run_guarded(&s.chunks[index]) {
            s.failed.store(true, Ordering::Release);
        }
        s.done.fetch_add(1, Ordering::Release);
    }
}

impl<C: Chunk> Drop for Pool<C> {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        {
            let _guard = self.shared.sleep.lock().unwrap_or_else(|e| e.into_inner());
            self.shared.wake.notify_all();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}
