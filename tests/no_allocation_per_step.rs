//! Every predictor's `observe` + `predict` allocates nothing once built, counted by a global
//! allocator wrapper on the test's own thread (the test harness's threads may allocate).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use teletwin::filters::{self, PredictorConfig, Sample};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.with(|c| c.get()) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn observe_and_predict_allocate_nothing() {
    let cfg = PredictorConfig::default();
    // Build everything and the inputs first.
    let mut predictors: Vec<_> = filters::all_names()
        .iter()
        .map(|n| filters::build(n, &cfg).unwrap())
        .collect();
    let samples: Vec<Sample> = (0..2000)
        .map(|k| {
            let t = k as f64 / 24.0;
            // Smooth motion, then a jump and a gap, so the re-initialisation paths run too.
            let jump = if k > 1000 { 1.0 } else { 0.0 };
            let gap = if k > 1500 { 1.0 } else { 0.0 };
            Sample::new(
                t + gap,
                [
                    0.4 * (0.7 * t).sin() + jump,
                    0.3 + 0.2 * (0.5 * t).cos(),
                    0.4 + 0.1 * (1.3 * t).sin(),
                ],
            )
        })
        .collect();
    let mut sink = 0.0;
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    for p in predictors.iter_mut() {
        for s in &samples {
            p.observe(s).unwrap();
            for frames in [7.0, 12.0, 22.0] {
                sink += p.predict(frames / 24.0)[0];
            }
        }
        p.restart();
    }
    COUNTING.with(|c| c.set(false));
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(sink.is_finite());
    assert_eq!(
        after - before,
        0,
        "{} allocations during observe/predict",
        after - before
    );
}
