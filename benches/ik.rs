//! One control tick of the chain IK on pybullet_data's Franka Panda (7 joints, position and
//! orientation), warm-started from the previous tick's solution along a 5 cm circle at 1 kHz, as
//! the Cartesian stylus mapping would run it; and one control of the loop's Cartesian drive on
//! `scenes/panda_pick_place.toml` (the stylus's forward kinematics, the scaled point, the IK tick
//! and the joint targets), the hand sweeping a circle. Needs `bash scripts/setup_pybullet_data.sh`
//! (the test command runs it); without pybullet_data it measures nothing.
//!
//! `cargo bench --bench ik`

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use teletwin::sim::ik::ChainIk;
use teletwin::sim::urdf::{LoadOptions, Model};

fn ik(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = root.join("target/pybullet_data/franka_panda/panda.urdf");
    let Ok(model) = Model::load(&path, &LoadOptions::default()) else {
        eprintln!("{}: not there, nothing measured", path.display());
        return;
    };
    let Some(hand) = model.link("panda_hand") else {
        return;
    };
    let ik = ChainIk::new(&model, hand);
    let start = ik.pose(&ik.rest);
    let mut q = ik.rest.clone();
    let mut k = 0u64;
    c.bench_function("panda chain IK, one warm-started tick", |b| {
        b.iter(|| {
            let a = std::f64::consts::TAU * (k % 2000) as f64 / 2000.0;
            k += 1;
            let mut target = start;
            target.translation.vector +=
                nalgebra::Vector3::new(0.05 * (a.cos() - 1.0), 0.05 * a.sin(), 0.0);
            if let Ok(s) = ik.solve(&q, black_box(&target), true, (1e-5, 1e-4), 50) {
                q = s.q;
            }
            black_box(q[0])
        })
    });
    let Ok(scene) = teletwin::sim::Scene::from_file(&root.join("scenes/panda_pick_place.toml"))
    else {
        return;
    };
    let Ok(mut drive) = teletwin::sim::drive::Drive::new(&scene, &model) else {
        return;
    };
    let home = drive.home_view();
    let mut k = 0u64;
    c.bench_function("panda Cartesian drive, one control", |b| {
        b.iter(|| {
            let a = std::f64::consts::TAU * (k % 2000) as f64 / 2000.0;
            k += 1;
            let hand = [
                home[0] + 0.15 * a.sin(),
                home[1] - 0.2 + 0.2 * a.cos(),
                home[2] + 0.1 * a.sin(),
            ];
            black_box(drive.targets(black_box(&hand))[0])
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = ik
}
criterion_main!(benches);
