//! Shared by the tests that drive the stand-in libHD (tests/hd_stub/hd_stub.c).
#![allow(dead_code)]

use std::thread::sleep;
use std::time::{Duration, Instant};

use libloading::Library;

/// The stand-in libHD, built by build.rs.
pub const STUB: &str = env!("TELETWIN_HD_STUB");
/// The stand-in without `hdScheduleAsynchronous`.
pub const STUB_INCOMPLETE: &str = env!("TELETWIN_HD_STUB_INCOMPLETE");

/// The stand-in's test controls.
pub struct Controls {
    pub _lib: Library,
    pub set_buttons: unsafe extern "C" fn(i32),
    pub fail_next: unsafe extern "C" fn(u32, i32),
    pub fault_at_frame: unsafe extern "C" fn(i64),
    pub set_nan: unsafe extern "C" fn(i32),
    pub frames: unsafe extern "C" fn() -> i64,
    pub max_force: unsafe extern "C" fn() -> f64,
    pub last_force: unsafe extern "C" fn(*mut f64),
    pub force_enabled: unsafe extern "C" fn() -> i32,
    pub running: unsafe extern "C" fn() -> i32,
    pub active: unsafe extern "C" fn() -> i32,
    pub path: unsafe extern "C" fn(f64, *mut f64),
}

impl Controls {
    pub fn load() -> Self {
        unsafe {
            let lib = Library::new(STUB).unwrap();
            macro_rules! f {
                ($n:literal) => {
                    *lib.get(concat!($n, "\0").as_bytes()).unwrap()
                };
            }
            Controls {
                set_buttons: f!("stub_set_buttons"),
                fail_next: f!("stub_fail_next"),
                fault_at_frame: f!("stub_fault_at_frame"),
                set_nan: f!("stub_set_nan"),
                frames: f!("stub_frames"),
                max_force: f!("stub_max_force"),
                last_force: f!("stub_last_force"),
                force_enabled: f!("stub_force_enabled"),
                running: f!("stub_running"),
                active: f!("stub_active_callbacks"),
                path: f!("stub_path"),
                _lib: lib,
            }
        }
    }
    pub fn last_force(&self) -> [f64; 3] {
        let mut f = [0.0; 3];
        unsafe { (self.last_force)(f.as_mut_ptr()) };
        f
    }
    pub fn frames(&self) -> i64 {
        unsafe { (self.frames)() }
    }
    /// Wait until the stand-in's servo thread has run `n` more frames (at most 5 s: the machine
    /// may be loaded).
    pub fn wait_frames(&self, n: i64) {
        let start = self.frames();
        let t = Instant::now();
        while self.frames() < start + n && t.elapsed() < Duration::from_secs(5) {
            sleep(Duration::from_millis(1));
        }
    }
}

/// The default scene and its arm.
pub fn default_scene() -> (teletwin::sim::Scene, teletwin::sim::Model) {
    let scene = teletwin::sim::Scene::from_file(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml"),
    )
    .unwrap();
    let model = teletwin::sim::Model::from_file(&scene.urdf_path()).unwrap();
    (scene, model)
}
