//! The pick-and-place scene at 1 kHz: one second of simulated time with the arm moving and the
//! gripper in contact (the carry phase of scenes/pick_place_script.csv, 6.2–7.2 s, after a
//! scripted grasp and lift). Real-time factor = 1 s / the measured time.
//!
//! `cargo bench --bench physics`

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use teletwin::sim::script::Script;
use teletwin::sim::{Model, Scene, Twin};

fn physics(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let Ok(scene) = Scene::from_file(&root.join("scenes/pick_place.toml")) else {
        return;
    };
    let Ok(model) = Model::from_file(&scene.urdf_path()) else {
        return;
    };
    let Ok(plan) = Script::from_file(&root.join("scenes/pick_place_script.csv")) else {
        return;
    };
    let home = scene.arm.home_rad;
    let drive = |t: &mut Twin, end: f64| plan.drive(t, &home, end);
    // Each sample starts grasped and lifted (6.2 s into the script, not timed) and carries the
    // cube towards the target for 1 s (6.2–7.2 s).
    let grasped = || {
        let mut t = Twin::new(&scene, &model).ok()?;
        drive(&mut t, 6.2);
        Some(t)
    };
    let mut g = c.benchmark_group("pick_place");
    g.sample_size(10);
    g.bench_function("1 s of sim, arm moving, cube grasped", |b| {
        b.iter_batched(
            grasped,
            |t| {
                let mut t = t?;
                drive(&mut t, 7.2);
                Some(black_box(t.object_pose()))
            },
            criterion::BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, physics);
criterion_main!(benches);
