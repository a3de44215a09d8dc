//! Per-frame cost of each predictor: one `observe` then one `predict` at 7, 12 and 22 frames
//! ahead (the thesis's 5+2, 10+2, 20+2), on real head motion where the shared data is present
//! (a synthetic motion otherwise).
//!
//! `cargo bench --bench predictors`

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use teletwin::filters::lkf::Lkf;
use teletwin::filters::ukf::Ukf;
use teletwin::filters::{self, Angles, Predictor, PredictorConfig, Sample};
use teletwin::trace::{self, LoadOptions, TraceFormat};

const FPS: f64 = 24.0;

/// Angles of a real trace at 24 fps, or a synthetic motion.
fn motion() -> Vec<Angles> {
    let path = Path::new("../shared/data/multiviewpoint360/user1_quaternion.txt");
    if let Ok(t) = trace::load(path, TraceFormat::Mvp360, &LoadOptions::default()) {
        if let Ok(r) = t.resample(FPS) {
            let q: Vec<Angles> = r
                .segments
                .iter()
                .flat_map(|s| s.samples.iter().map(|s| s.q))
                .collect();
            if q.len() > 1000 {
                return q;
            }
        }
    }
    (0..5000)
        .map(|k| {
            let t = k as f64 / FPS;
            [
                0.5 * (0.7 * t).sin(),
                0.3 * (1.3 * t).cos(),
                0.2 * (0.4 * t).sin(),
            ]
        })
        .collect()
}

fn run<P: Predictor>(c: &mut Criterion, group: &str, mut p: P, q: &[Angles]) {
    let mut g = c.benchmark_group(group);
    for frames in [7u32, 12, 22] {
        let h = frames as f64 / FPS;
        let mut k = 0usize;
        g.bench_with_input(BenchmarkId::new("observe+predict", frames), &h, |b, &h| {
            b.iter(|| {
                let s = Sample::new(k as f64 / FPS, q[k % q.len()]);
                k += 1;
                // A filter error (none occurs on this data) would only skip the update.
                let _ = p.observe(black_box(&s));
                black_box(p.predict(black_box(h)))
            })
        });
    }
    g.finish();
}

fn predictors(c: &mut Criterion) {
    let q = motion();
    let cfg = PredictorConfig::default();
    run(c, "lkf", Lkf::new(&cfg.lkf, &cfg.robust), &q);
    if let Ok(u) = Ukf::new(&cfg.ukf, &cfg.robust) {
        run(c, "ukf", u, &q);
    }
    for name in [
        "hold",
        "ekf",
        "cakf",
        "desp",
        "adaptive",
        "imm",
        "ar",
        "nn",
        "sg-lkf",
        "sg-ukf",
        "sg-adaptive",
    ] {
        if let Ok(p) = filters::build(name, &cfg) {
            run(c, name, p, &q);
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = predictors
}
criterion_main!(benches);
