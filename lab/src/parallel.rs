//! Independent jobs on a few threads (the lab's trials, the learning's collection and
//! evaluation): each job's result depends only on its input, so the results, in input
//! order, are the same for any number of threads.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// `f` of every item, on `jobs` threads (at least one), in the items' order.
pub fn map<T: Sync, R: Send>(items: &[T], jobs: usize, f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|sc| {
        for _ in 0..jobs.clamp(1, items.len().max(1)) {
            sc.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= items.len() {
                        break;
                    }
                    let r = f(&items[k]);
                    *slots[k].lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
                }
            });
        }
    });
    slots
        .into_iter()
        .map(|s| {
            s.into_inner()
                .unwrap_or_else(|p| p.into_inner())
                .expect("every job ran (a panic in one ends the scope first)")
        })
        .collect()
}

/// Threads to use: `n`, or one per CPU when 0.
pub fn jobs(n: usize) -> usize {
    if n > 0 {
        n
    } else {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn results_come_in_input_order_on_any_thread_count() {
        let items: Vec<u64> = (0..37).collect();
        let one = super::map(&items, 1, |x| x * x);
        assert_eq!(one, items.iter().map(|x| x * x).collect::<Vec<_>>());
        assert_eq!(super::map(&items, 4, |x| x * x), one);
        assert!(super::map(&[] as &[u64], 3, |x| *x).is_empty());
    }
}
