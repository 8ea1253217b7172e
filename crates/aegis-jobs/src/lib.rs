//! The one work-queue pool of the project: episodes, demonstrations and
//! studies all run through [`run`].
//!
//! Workers are scoped threads that take the next job index from a shared
//! counter, so a slow job never holds up the others. Each worker builds its
//! own state once (a world, policies, cached gates); results come back in job
//! order, whatever the thread count, so callers stay deterministic.
//!
//! **Errors.** The first error stops the pool: no worker starts a new job after
//! it, jobs already running finish, and [`run`] returns the error of the
//! lowest-numbered job that failed (so the report does not depend on thread
//! timing when several jobs fail). A worker whose state cannot be built is an
//! error too. A panic in a job is not caught: it propagates to the caller.
//!
//! Hand-written rather than taken from rayon because the workers need
//! per-thread state that is expensive to build (rayon's `map_init` rebuilds
//! it per split), and because stopping at the first error and reporting the
//! lowest failing job are the contract here.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Runs `f` inside a one-thread rayon pool of its own.
///
/// candle's CPU kernels for layer norms and softmax split their rows with
/// rayon. Called from a plain thread, each such call is queued on rayon's
/// global pool and the caller sleeps until it is done, so every thread's
/// kernels waited on that pool's one thread (the binary keeps it at one).
/// Inside a one-thread pool of the caller's own, the same rows run inline, in
/// the same order, with the same bits. Every worker of [`run`] runs in one,
/// and so does the binary's main thread. Without a pool (the OS refused a
/// thread) `f` still runs, only slower.
pub fn in_own_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        Ok(pool) => pool.install(f),
        Err(_) => f(),
    }
}

/// Runs `work(state, index, job)` for every job on up to `threads` threads
/// (at least one, at most one per job). `init` builds each worker's state;
/// `done` is called after every finished job (for progress bars).
pub fn run<J, S, T, E>(
    jobs: &[J],
    threads: usize,
    init: impl Fn() -> Result<S, E> + Sync,
    work: impl Fn(&mut S, usize, &J) -> Result<T, E> + Sync,
    done: impl Fn() + Sync,
) -> Result<Vec<T>, E>
where
    J: Sync,
    T: Send,
    E: Send,
{
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let results: Mutex<Vec<Option<T>>> = Mutex::new((0..jobs.len()).map(|_| None).collect());
    // (job index, error); an `init` failure counts as the job it would have taken.
    let failure: Mutex<Option<(usize, E)>> = Mutex::new(None);
    let fail = |index: usize, e: E| {
        stop.store(true, Ordering::SeqCst);
        let mut f = failure.lock().expect("the lock is never poisoned");
        if f.as_ref().is_none_or(|(i, _)| index < *i) {
            *f = Some((index, e));
        }
    };
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, jobs.len().max(1)) {
            scope.spawn(|| {
                let body = || {
                    let mut state = None;
                    loop {
                        if stop.load(Ordering::SeqCst) {
                            return;
                        }
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        let Some(job) = jobs.get(i) else { return };
                        let s = match &mut state {
                            Some(s) => s,
                            None => match init() {
                                Ok(s) => state.insert(s),
                                Err(e) => return fail(i, e),
                            },
                        };
                        match work(s, i, job) {
                            Ok(r) => {
                                results.lock().expect("the lock is never poisoned")[i] = Some(r)
                            }
                            Err(e) => return fail(i, e),
                        }
                        done();
                    }
                };
                in_own_pool(body)
            });
        }
    });
    if let Some((_, e)) = failure.into_inner().expect("the lock is never poisoned") {
        return Err(e);
    }
    Ok(results
        .into_inner()
        .expect("the lock is never poisoned")
        .into_iter()
        .map(|r| r.expect("every job ran when none failed"))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_job_order_for_any_thread_count() {
        let jobs: Vec<u64> = (0..200).collect();
        let want: Vec<u64> = jobs.iter().map(|j| j * j).collect();
        for threads in [0, 1, 2, 7, 64, 500] {
            let got = run(
                &jobs,
                threads,
                || Ok::<_, ()>(()),
                |_, _, j| Ok(j * j),
                || {},
            )
            .unwrap();
            assert_eq!(got, want, "threads = {threads}");
        }
        let none: Vec<u64> = run(
            &[] as &[u64],
            4,
            || Ok::<_, ()>(()),
            |_, _, j| Ok(*j),
            || {},
        )
        .unwrap();
        assert!(none.is_empty());
    }

    #[test]
    fn each_worker_builds_its_state_once() {
        let built = AtomicUsize::new(0);
        let jobs: Vec<usize> = (0..50).collect();
        let uses = run(
            &jobs,
            3,
            || {
                built.fetch_add(1, Ordering::SeqCst);
                Ok::<usize, ()>(0)
            },
            |count, _, _| {
                *count += 1;
                Ok(*count)
            },
            || {},
        )
        .unwrap();
        assert!((1..=3).contains(&built.load(Ordering::SeqCst)));
        assert_eq!(uses.len(), 50);
    }

    #[test]
    fn the_first_error_stops_the_pool_and_the_lowest_failing_job_is_reported() {
        let jobs: Vec<usize> = (0..10_000).collect();
        let ran = AtomicUsize::new(0);
        let err = run(
            &jobs,
            4,
            || Ok::<_, String>(()),
            |_, i, _| {
                ran.fetch_add(1, Ordering::SeqCst);
                if i == 40 || i == 41 {
                    Err(format!("job {i} failed"))
                } else {
                    Ok(())
                }
            },
            || {},
        )
        .unwrap_err();
        // Whichever of 40 and 41 failed first, 40 is named when both ran; 41
        // alone is possible only if the pool stopped before 40 started, which
        // the counter order rules out (40 is taken before 41).
        assert!(err == "job 40 failed" || err == "job 41 failed", "{err}");
        assert!(
            ran.load(Ordering::SeqCst) < 1_000,
            "the pool went on after the error"
        );
        // With one thread the order is exact.
        let err = run(
            &jobs,
            1,
            || Ok::<_, String>(()),
            |_, i, _| {
                if i >= 7 {
                    Err(format!("job {i}"))
                } else {
                    Ok(())
                }
            },
            || {},
        )
        .unwrap_err();
        assert_eq!(err, "job 7");
    }

    #[test]
    fn a_worker_that_cannot_start_is_an_error() {
        let err = run(
            &[1, 2, 3],
            2,
            || Err::<(), _>("no policy"),
            |_, _, j| Ok(*j),
            || {},
        )
        .unwrap_err();
        assert_eq!(err, "no policy");
    }

    #[test]
    fn each_worker_runs_its_jobs_inside_a_one_thread_rayon_pool_of_its_own() {
        // Outside any pool a thread has no rayon index; inside its worker's pool
        // it is that pool's only thread, so rayon calls in a job run inline.
        assert_eq!(rayon::current_thread_index(), None);
        let jobs: Vec<usize> = (0..64).collect();
        let seen = run(
            &jobs,
            4,
            || Ok::<_, ()>(()),
            |_, _, _| {
                let inner: Vec<usize> = {
                    use rayon::prelude::*;
                    (0..100usize).into_par_iter().map(|i| i * 2).collect()
                };
                assert_eq!(inner, (0..100).map(|i| i * 2).collect::<Vec<_>>());
                Ok((rayon::current_thread_index(), rayon::current_num_threads()))
            },
            || {},
        )
        .unwrap();
        assert!(seen.iter().all(|&s| s == (Some(0), 1)), "{seen:?}");
    }

    #[test]
    fn progress_is_called_once_per_finished_job() {
        let n = AtomicUsize::new(0);
        run(
            &[0u8; 37],
            5,
            || Ok::<_, ()>(()),
            |_, _, _| Ok(()),
            || {
                n.fetch_add(1, Ordering::SeqCst);
            },
        )
        .unwrap();
        assert_eq!(n.load(Ordering::SeqCst), 37);
    }
}
