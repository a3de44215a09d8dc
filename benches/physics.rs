//! The pick-and-place scene at 1 kHz: one second of simulated time with the arm moving and the
//! gripper in contact (the carry phase of scenes/pick_place_script.csv, 6.2–7.2 s, after a
//! scripted grasp and lift). Real-time factor = 1 s / the measured time. Measured twice in the
//! same run: with the scene's solver settings and with the former ones
//! ([`Physics::previous`]), so that their ratio holds on a noisy machine.
//!
//! `cargo bench --bench physics`

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use criterion::{criterion_group, criterion_main, Criterion};
use teletwin::sim::scene::Physics;
use teletwin::sim::script::Script;
use teletwin::sim::{Model, Scene, Twin};

/// Counts heap allocations (and reallocations), so that the bench can print how many a step makes.
struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let home = scene.arm.home3();
    let drive = |t: &mut Twin, end: f64| plan.drive(t, &home, end);
    let mut former = scene.clone();
    former.physics = Physics::previous();
    let mut g = c.benchmark_group("pick_place");
    g.sample_size(10);
    for (name, sc) in [
        ("1 s of sim, arm moving, cube grasped", &scene),
        (
            "1 s of sim, arm moving, cube grasped, former settings",
            &former,
        ),
    ] {
        // Each sample starts grasped and lifted (6.2 s into the script, not timed) and carries
        // the cube towards the target for 1 s (6.2–7.2 s).
        let grasped = || {
            let mut t = Twin::new(sc, &model).ok()?;
            drive(&mut t, 6.2);
            Some(t)
        };
        if let Some(mut t) = grasped() {
            let before = ALLOCATIONS.load(Ordering::Relaxed);
            drive(&mut t, 7.2);
            let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
            println!("{name}: {:.1} heap allocations a step", n as f64 / 1000.0);
        }
        g.bench_function(name, |b| {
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
    }
    g.finish();
}

criterion_group!(benches, physics);
criterion_main!(benches);
