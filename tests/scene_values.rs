//! Every number in a scene is checked: random values put into any numeric key of the default
//! scene give an error naming a key, or a scene whose every number is finite and whose twin
//! builds and steps to finite poses — never NaN inside.

use std::path::Path;

use proptest::prelude::*;
use teletwin::sim::{Scene, Twin};

/// The key paths of every number in a TOML document (`object.start_m[1]`).
fn numeric_keys(v: &toml::Value, key: &str, out: &mut Vec<String>) {
    match v {
        toml::Value::Float(_) | toml::Value::Integer(_) => out.push(key.to_string()),
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numeric_keys(x, &format!("{key}[{i}]"), out);
            }
        }
        toml::Value::Table(t) => {
            for (k, x) in t {
                let key = if key.is_empty() {
                    k.clone()
                } else {
                    format!("{key}.{k}")
                };
                numeric_keys(x, &key, out);
            }
        }
        _ => {}
    }
}

/// The value at `key` in `v`, to replace.
fn at<'a>(v: &'a mut toml::Value, key: &str) -> &'a mut toml::Value {
    let mut cur = v;
    for part in key.split('.') {
        let (name, index) = match part.split_once('[') {
            Some((n, rest)) => (n, Some(rest)),
            None => (part, None),
        };
        cur = &mut cur[name];
        if let Some(rest) = index {
            for i in rest.split('[') {
                let i: usize = i.trim_end_matches(']').parse().unwrap();
                cur = &mut cur[i];
            }
        }
    }
    cur
}

fn default_scene() -> (toml::Value, Vec<String>) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("scenes/pick_place.toml")).unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    let mut keys = Vec::new();
    numeric_keys(&v, "", &mut keys);
    (v, keys)
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(1e-300),
        Just(-1e-300),
        Just(1e300),
        Just(0.0),
        Just(-1.0),
        -10.0..10.0f64,
        any::<f64>(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn a_random_number_anywhere_is_refused_by_name_or_makes_a_sound_scene(
        picks in proptest::collection::vec((any::<prop::sample::Index>(), value()), 1..4)
    ) {
        let (mut doc, keys) = default_scene();
        for (k, x) in &picks {
            let key = &keys[k.index(keys.len())];
            let slot = at(&mut doc, key);
            *slot = match slot {
                // An integer key gets an integer (or the float, which the reader must refuse).
                toml::Value::Integer(_) if x.is_finite() && x.abs() < 1e6 => {
                    toml::Value::Integer(x.round() as i64)
                }
                _ => toml::Value::Float(*x),
            };
        }
        let text = toml::to_string(&doc).unwrap();
        match Scene::parse_str(&text, "random.toml") {
            Err(e) => {
                let e = e.to_string();
                prop_assert!(e.contains("at `"), "{e}");
                prop_assert!(e.len() < 400, "{e}");
            }
            Ok(mut scene) => {
                let back = toml::Value::try_from(&scene).unwrap();
                let mut all = Vec::new();
                numeric_keys(&back, "", &mut all);
                for key in &all {
                    if let toml::Value::Float(x) = at(&mut back.clone(), key) {
                        prop_assert!(x.is_finite(), "{key} = {x} accepted");
                    }
                }
                scene.dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
                // A scene the reader accepts builds a twin, or says why; a twin it builds moves
                // to finite poses.
                if let Ok(model) = scene.model() {
                    if let Ok(mut twin) = Twin::new(&scene, &model) {
                        for _ in 0..50 {
                            twin.step();
                        }
                        let p = twin.object_pose().translation.vector;
                        prop_assert!(p.iter().all(|x| x.is_finite()), "object at {p:?}");
                    }
                }
            }
        }
    }
}

/// The findings, each by name.
#[test]
fn the_reported_non_finite_and_degenerate_values_are_refused_by_key() {
    let (doc, _) = default_scene();
    // Unchanged, the document read back the property test's way builds a twin (so its sound
    // scenes are stepped, not skipped).
    let mut scene = Scene::parse_str(&toml::to_string(&doc).unwrap(), "s.toml").unwrap();
    scene.dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    Twin::new(&scene, &scene.model().unwrap()).unwrap();
    for (key, x, named) in [
        ("object.start_m[0]", f64::NAN, "object.start_m[0]"),
        ("arm.home_rad[1]", f64::NAN, "arm.home_rad[1]"),
        ("mapping.min_rad[2]", f64::NAN, "mapping.min_rad[2]"),
        ("camera.eye_m[0]", f64::NAN, "camera.eye_m[0]"),
        (
            "lights[0].direction[2]",
            f64::INFINITY,
            "lights[0].direction[2]",
        ),
        ("camera.fov_y_deg", 1e-300, "camera.fov_y_deg"),
    ] {
        let mut d = doc.clone();
        *at(&mut d, key) = toml::Value::Float(x);
        let e = Scene::parse_str(&toml::to_string(&d).unwrap(), "s.toml").unwrap_err();
        assert!(
            e.to_string().contains(&format!("at `{named}`")),
            "{key}: {e}"
        );
    }
    // The eye on the point it looks at; a light with no direction.
    let mut d = doc.clone();
    let look = at(&mut d, "camera.look_at_m").clone();
    *at(&mut d, "camera.eye_m") = look;
    let e = Scene::parse_str(&toml::to_string(&d).unwrap(), "s.toml").unwrap_err();
    assert!(e.to_string().contains("camera.look_at_m"), "{e}");
    let mut d = doc.clone();
    *at(&mut d, "lights[0].direction") = toml::Value::try_from([0.0, 0.0, 0.0]).unwrap();
    let e = Scene::parse_str(&toml::to_string(&d).unwrap(), "s.toml").unwrap_err();
    assert!(e.to_string().contains("lights[0].direction"), "{e}");
}
