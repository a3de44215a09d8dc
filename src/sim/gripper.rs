//! The gripper of a URDF arm as the twin sees it: which links are fingers and which side of the
//! grasp each is on, and, for `teletwin robot init`, where its fingers open and close, the point
//! between its pads, the direction it approaches along and the direction it closes along.
//!
//! The twin drives one gripper joint (the scene's `gripper_joint`); every joint that mimics it
//! (in the URDF, or by the scene's `[arm.gripper_mimic]`) moves with it. Those joints' links and
//! everything below them are the **fingers**. A grasp needs the object pressed from two sides,
//! so each finger link is put on one of two **sides**: the driving joint's side (0), or the
//! other (1), by which side of the fingers' common centre it lies on, seen along the driving
//! finger's offset from that centre. A parallel jaw's two fingers are one per side; a
//! three-finger hand's thumb is on one side and its two fingers on the other (or one finger
//! beside the thumb, if it is the driver).
//!
//! [`Geometry::of`] measures from the collision shapes (mesh vertices included) with every
//! finger joint at either end of its range: the end where a finger's points lie farther from
//! the fingers' centre is its open end.

use nalgebra::{Isometry3, Point3, Unit, Vector3};

use super::urdf::{JointKind, Model, Placed, Shape};

/// The links below `link`, itself included, parents before children.
pub fn subtree(model: &Model, link: usize) -> Vec<usize> {
    subtree_through(model, link, |_| true)
}

/// The links below `link` through the joints `through` takes, itself included, parents before
/// children.
pub fn subtree_through(
    model: &Model,
    link: usize,
    through: impl Fn(&super::urdf::Joint) -> bool,
) -> Vec<usize> {
    let mut out = vec![link];
    let mut k = 0;
    while k < out.len() {
        let l = out[k];
        out.extend(
            model
                .joints
                .iter()
                .filter(|j| j.parent == l && through(j))
                .map(|j| j.child),
        );
        k += 1;
    }
    out
}

/// The joints that move with `driver`: itself, then every joint mimicking it.
pub fn finger_joints(model: &Model, driver: usize) -> Vec<usize> {
    let mut out = vec![driver];
    out.extend(
        model
            .joints
            .iter()
            .enumerate()
            .filter(|(i, j)| *i != driver && j.mimic.is_some_and(|m| m.0 == driver))
            .map(|(i, _)| i),
    );
    out
}

/// Points of a shape in its link's frame: a box's corners, a sphere's poles, a cylinder's or a
/// capsule's rims, a mesh's vertices (at most about 2 000 of them, evenly taken; its origin alone
/// when `meshes` is false or the file cannot be read).
pub fn shape_points(placed: &Placed, meshes: bool) -> Vec<Point3<f64>> {
    let local: Vec<Point3<f64>> = match &placed.shape {
        Shape::Box(size) => {
            let h = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
            (0..8)
                .map(|c| {
                    let s = |bit: usize| if c >> bit & 1 == 1 { 1.0 } else { -1.0 };
                    Point3::new(s(0) * h[0], s(1) * h[1], s(2) * h[2])
                })
                .collect()
        }
        Shape::Sphere(r) => {
            let mut v = Vec::new();
            for axis in 0..3 {
                for s in [-1.0, 1.0] {
                    let mut p = Point3::origin();
                    p[axis] = s * r;
                    v.push(p);
                }
            }
            v
        }
        Shape::Cylinder { radius, length } | Shape::Capsule { radius, length } => {
            let cap = if matches!(placed.shape, Shape::Capsule { .. }) {
                *radius
            } else {
                0.0
            };
            let mut v = Vec::new();
            for z in [-length / 2.0, length / 2.0] {
                for k in 0..8 {
                    let a = std::f64::consts::TAU * k as f64 / 8.0;
                    v.push(Point3::new(radius * a.cos(), radius * a.sin(), z));
                }
            }
            v.push(Point3::new(0.0, 0.0, -length / 2.0 - cap));
            v.push(Point3::new(0.0, 0.0, length / 2.0 + cap));
            v
        }
        Shape::Mesh { path, scale } => match meshes
            .then(|| super::mesh::vertices(path, *scale))
            .and_then(Result::ok)
        {
            Some(all) if !all.is_empty() => {
                let every = all.len().div_ceil(2000);
                all.iter()
                    .step_by(every)
                    .map(|p| Point3::new(p[0], p[1], p[2]))
                    .collect()
            }
            _ => vec![Point3::origin()],
        },
    };
    local.into_iter().map(|p| placed.pose * p).collect()
}

/// Each finger link that has collision shapes, with its side (see the module docs), at joint
/// positions `q` (all joints, mimics resolved): for the twin's contact bookkeeping. Cheap: a
/// link's place is the mean of its collision shapes' origins.
pub fn finger_sides(model: &Model, driver: usize, q: &[f64]) -> Vec<(usize, usize)> {
    let poses = model.link_poses(q);
    let mut links: Vec<usize> = Vec::new();
    for ji in finger_joints(model, driver) {
        for l in subtree(model, model.joints[ji].child) {
            if !links.contains(&l) && !model.links[l].collisions.is_empty() {
                links.push(l);
            }
        }
    }
    let place = |l: usize| {
        let c = &model.links[l].collisions;
        let sum: Vector3<f64> = c.iter().map(|p| p.pose.translation.vector).sum();
        poses[l] * Point3::from(sum / c.len() as f64)
    };
    let own = subtree(model, model.joints[driver].child);
    sides(&links, &own, place)
}

/// Sides of `links` around their common centre, seen along the mean offset of the `own` ones
/// (the driving finger's) from it; `own` links are side 0.
fn sides(
    links: &[usize],
    own: &[usize],
    place: impl Fn(usize) -> Point3<f64>,
) -> Vec<(usize, usize)> {
    if links.is_empty() {
        return Vec::new();
    }
    let at: Vec<Point3<f64>> = links.iter().map(|&l| place(l)).collect();
    let centre = at.iter().map(|p| p.coords).sum::<Vector3<f64>>() / at.len() as f64;
    let mine: Vec<Vector3<f64>> = links
        .iter()
        .zip(&at)
        .filter(|(l, _)| own.contains(l))
        .map(|(_, p)| p.coords)
        .collect();
    let towards = if mine.is_empty() {
        Vector3::zeros()
    } else {
        mine.iter().sum::<Vector3<f64>>() / mine.len() as f64 - centre
    };
    links
        .iter()
        .zip(&at)
        .map(|(&l, p)| {
            let side = if own.contains(&l) || (p.coords - centre).dot(&towards) > 1e-9 {
                0
            } else {
                1
            };
            (l, side)
        })
        .collect()
}

/// One finger joint's two ends, in its own unit (metres or radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ends {
    /// The joint.
    pub joint: usize,
    /// Where its finger is farthest from the others.
    pub open: f64,
    /// The other end of its range.
    pub closed: f64,
}

/// What [`Geometry::of`] measures of a gripper, in the frame of the link its fingers hang from.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    /// The link the fingers hang from (the driving joint's parent).
    pub hand: usize,
    /// The driving joint's ends, then every other commanded finger joint's (not those that
    /// mimic the driver: they follow it).
    pub fingers: Vec<Ends>,
    /// The point between the finger pads, half a pad's depth up from the tips, open.
    pub grasp_point: Vector3<f64>,
    /// From the hand toward the fingertips.
    pub approach: Unit<Vector3<f64>>,
    /// From side 0 toward side 1, square to `approach`.
    pub closing: Unit<Vector3<f64>>,
    /// Gap between the two sides' pads, open (metres, along `closing`).
    pub gap_open_m: f64,
    /// The same with every finger closed (negative where the fingers would pass each other).
    pub gap_closed_m: f64,
    /// From the fingertips up to the grasp point, metres.
    pub tip_below_m: f64,
}

/// Why a gripper cannot be measured.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("gripper `{joint}`: {why}")]
pub struct GeometryError {
    /// The driving joint.
    pub joint: String,
    /// What is missing.
    pub why: String,
}

impl Geometry {
    /// Measure the gripper driven by `driver` whose other finger joints are `others` (each moves
    /// between its own ends as the driver moves between its own), with `base_q` for every other
    /// joint; the closing ends found as the module docs say.
    pub fn of(
        model: &Model,
        driver: usize,
        others: &[usize],
        base_q: &[f64],
    ) -> Result<Geometry, GeometryError> {
        let fail = |why: String| GeometryError {
            joint: model.joints[driver].name.clone(),
            why,
        };
        let hand = model.joints[driver].parent;
        // The commanded joints (the driver and `others`), then the joints mimicking the driver.
        let commanded: Vec<usize> = std::iter::once(driver)
            .chain(others.iter().copied())
            .collect();
        let mut all = commanded.clone();
        all.extend(
            finger_joints(model, driver)
                .into_iter()
                .filter(|j| !commanded.contains(j)),
        );
        for &ji in &commanded {
            let j = &model.joints[ji];
            if !matches!(j.kind, JointKind::Prismatic | JointKind::Revolute) {
                return Err(fail(format!(
                    "finger joint `{}` is {:?}: a finger needs a prismatic or revolute joint \
                     with limits",
                    j.name, j.kind
                )));
            }
            if !(j.limits.0.is_finite() && j.limits.1.is_finite() && j.limits.1 > j.limits.0) {
                return Err(fail(format!(
                    "finger joint `{}` has no range ({} to {})",
                    j.name, j.limits.0, j.limits.1
                )));
            }
        }
        // Each finger's links (a link belongs to the deepest finger joint above it) and their
        // collision points in their own frames.
        let mut owner: Vec<(usize, usize)> = Vec::new();
        for (k, &ji) in all.iter().enumerate() {
            for l in subtree(model, model.joints[ji].child) {
                match owner.iter_mut().find(|(link, _)| *link == l) {
                    Some(o) => o.1 = k,
                    None => owner.push((l, k)),
                }
            }
        }
        let points: Vec<(usize, usize, Vec<Point3<f64>>)> = owner
            .iter()
            .filter(|(l, _)| !model.links[*l].collisions.is_empty())
            .map(|&(l, k)| {
                let pts = model.links[l]
                    .collisions
                    .iter()
                    .flat_map(|c| shape_points(c, true))
                    .collect();
                (l, k, pts)
            })
            .collect();
        if points.is_empty() {
            return Err(fail(
                "its fingers have no collision shapes: nothing of them could touch the object"
                    .into(),
            ));
        }
        let mid = |ji: usize| 0.5 * (model.joints[ji].limits.0 + model.joints[ji].limits.1);
        let hand_frame = |q: &[f64]| -> Vec<Isometry3<f64>> {
            let q = model.resolve_mimics(q);
            let poses = model.link_poses(&q);
            let inv = poses[hand].inverse();
            poses.iter().map(|p| inv * p).collect()
        };
        let cloud = |poses: &[Isometry3<f64>], finger: Option<usize>| -> Vec<Point3<f64>> {
            points
                .iter()
                .filter(|(_, k, _)| finger.is_none_or(|f| f == *k))
                .flat_map(|(l, _, pts)| pts.iter().map(|p| poses[*l] * p))
                .collect()
        };
        let mean = |pts: &[Point3<f64>]| {
            pts.iter().map(|p| p.coords).sum::<Vector3<f64>>() / pts.len().max(1) as f64
        };
        // Every finger at mid-range: the centre.
        let mut q = base_q.to_vec();
        q.resize(model.joints.len(), 0.0);
        for &ji in &commanded {
            q[ji] = mid(ji);
        }
        let centre = mean(&cloud(&hand_frame(&q), None));
        // Each finger's open end: where its points lie farthest from the centre.
        let mut fingers = Vec::new();
        for (k, &ji) in commanded.iter().enumerate() {
            let (lo, hi) = model.joints[ji].limits;
            let spread = |v: f64| {
                let mut qq = q.clone();
                qq[ji] = v;
                let pts = cloud(&hand_frame(&qq), Some(k));
                pts.iter().map(|p| (p.coords - centre).norm()).sum::<f64>()
                    / pts.len().max(1) as f64
            };
            let (open, closed) = if spread(hi) >= spread(lo) {
                (hi, lo)
            } else {
                (lo, hi)
            };
            fingers.push(Ends {
                joint: ji,
                open,
                closed,
            });
        }
        let at = |open: bool| {
            let mut qq = q.clone();
            for e in &fingers {
                qq[e.joint] = if open { e.open } else { e.closed };
            }
            hand_frame(&qq)
        };
        let (open_poses, closed_poses) = (at(true), at(false));
        // Sides, open, around the fingers' centre.
        let place = |l: usize| {
            let pts: Vec<Point3<f64>> = points
                .iter()
                .filter(|(link, _, _)| *link == l)
                .flat_map(|(_, _, pts)| pts.iter().map(|p| open_poses[l] * p))
                .collect();
            Point3::from(mean(&pts))
        };
        let links: Vec<usize> = points.iter().map(|(l, _, _)| *l).collect();
        let own: Vec<usize> = points
            .iter()
            .filter(|(_, k, _)| *k == 0)
            .map(|(l, _, _)| *l)
            .collect();
        let side_of = sides(&links, &own, place);
        let side_cloud = |poses: &[Isometry3<f64>], side: usize| -> Vec<Point3<f64>> {
            points
                .iter()
                .filter(|(l, _, _)| side_of.iter().any(|&(sl, s)| sl == *l && s == side))
                .flat_map(|(l, _, pts)| pts.iter().map(|p| poses[*l] * p))
                .collect()
        };
        let (s0, s1) = (side_cloud(&open_poses, 0), side_cloud(&open_poses, 1));
        if s0.is_empty() || s1.is_empty() {
            return Err(fail(
                "all its fingers are on one side: nothing would press the object from the other \
                 (name the opposing finger joints with --gripper)"
                    .into(),
            ));
        }
        // The approach: from the hand to the middle of the two sides (a side of two fingers
        // counts as much as one of one).
        let approach = Unit::try_new(0.5 * (mean(&s0) + mean(&s1)), 1e-6)
            .unwrap_or_else(|| Unit::new_normalize(Vector3::z()));
        let all_open = cloud(&open_poses, None);
        let across = mean(&s1) - mean(&s0);
        let across = across - approach.into_inner() * across.dot(&approach);
        let closing = Unit::try_new(across, 1e-6).ok_or_else(|| {
            fail("its two sides do not face each other across the approach axis".into())
        })?;
        // The pads: each side's points within 3 cm of its tips.
        let depth = |p: &Point3<f64>| p.coords.dot(&approach);
        let tip = all_open.iter().map(depth).fold(f64::NEG_INFINITY, f64::max);
        let pad = |pts: Vec<Point3<f64>>| -> Vec<Point3<f64>> {
            let end = pts.iter().map(depth).fold(f64::NEG_INFINITY, f64::max);
            pts.into_iter().filter(|p| depth(p) > end - 0.03).collect()
        };
        let gap = |poses: &[Isometry3<f64>]| {
            let a = pad(side_cloud(poses, 0));
            let b = pad(side_cloud(poses, 1));
            let inner0 = a
                .iter()
                .map(|p| p.coords.dot(&closing))
                .fold(f64::NEG_INFINITY, f64::max);
            let inner1 = b
                .iter()
                .map(|p| p.coords.dot(&closing))
                .fold(f64::INFINITY, f64::min);
            inner1 - inner0
        };
        let gap_open_m = gap(&open_poses);
        let gap_closed_m = gap(&closed_poses);
        let pads0 = pad(s0);
        let pads1 = pad(s1);
        let lateral = 0.5 * (mean(&pads0) + mean(&pads1));
        let lateral = lateral - approach.into_inner() * lateral.dot(&approach);
        let tip_below_m = 0.015;
        let grasp_point = lateral + approach.into_inner() * (tip - tip_below_m);
        Ok(Geometry {
            hand,
            fingers,
            grasp_point,
            approach,
            closing,
            gap_open_m,
            gap_closed_m,
            tip_below_m,
        })
    }
}

/// The joint names of the gripper [`attach_parallel_jaw`] adds: the driving finger, the
/// mimicking one.
pub const ATTACHED_FINGERS: [&str; 2] =
    ["attached_finger_left_joint", "attached_finger_right_joint"];

/// Fix a simple parallel-jaw gripper to `link` at `at` (in the link's frame; the gripper's +z
/// is its approach): a 9 × 3 × 2 cm, 300 g palm and two 1.5 × 2 × 5 cm, 50 g fingers, each
/// sliding 0 to 4 cm outwards along the palm's y (40 N), the right mimicking the left; joints
/// named [`ATTACHED_FINGERS`] (and `attached_gripper_joint`), links `attached_*`. For an arm
/// whose URDF has no gripper: a scene's `[arm.attached_gripper]`.
pub fn attach_parallel_jaw(model: &mut Model, link: usize, at: Isometry3<f64>) {
    use super::urdf::{Joint, Link};
    let grey = Some([0.3, 0.3, 0.32, 1.0]);
    let solid = |name: &str, mass: f64, size: [f64; 3], centre: Vector3<f64>| {
        let shape = Placed {
            pose: Isometry3::translation(centre.x, centre.y, centre.z),
            shape: Shape::Box(size),
            rgba: None,
        };
        let [x, y, z] = size;
        Link {
            name: name.to_string(),
            mass,
            inertia: nalgebra::Matrix3::from_diagonal(&Vector3::new(
                mass / 12.0 * (y * y + z * z),
                mass / 12.0 * (x * x + z * z),
                mass / 12.0 * (x * x + y * y),
            )),
            inertial_pose: shape.pose,
            visuals: vec![Placed {
                rgba: grey,
                ..shape.clone()
            }],
            collisions: vec![shape],
        }
    };
    let base = model.links.len();
    model.links.push(solid(
        "attached_palm",
        0.3,
        [0.09, 0.03, 0.02],
        Vector3::new(0.0, 0.0, 0.01),
    ));
    let joint = |name: &str, kind, parent, child, origin, axis: Vector3<f64>, mimic| Joint {
        name: name.to_string(),
        kind,
        parent,
        child,
        origin,
        axis: Unit::new_normalize(axis),
        limits: if kind == JointKind::Fixed {
            (0.0, 0.0)
        } else {
            (0.0, 0.04)
        },
        effort: 40.0,
        velocity: 0.2,
        mimic,
    };
    let first = model.joints.len();
    model.joints.push(joint(
        "attached_gripper_joint",
        JointKind::Fixed,
        link,
        base,
        at,
        Vector3::z(),
        None,
    ));
    for (k, (name, side)) in [
        ("attached_finger_left", 1.0),
        ("attached_finger_right", -1.0),
    ]
    .into_iter()
    .enumerate()
    {
        model.links.push(solid(
            name,
            0.05,
            [0.015, 0.02, 0.05],
            Vector3::new(0.0, side * 0.01, 0.025),
        ));
        model.joints.push(joint(
            ATTACHED_FINGERS[k],
            JointKind::Prismatic,
            base,
            base + 1 + k,
            Isometry3::translation(0.0, side * 0.005, 0.02),
            Vector3::new(0.0, side, 0.0),
            (k == 1).then_some((first + 1, 1.0, 0.0)),
        ));
    }
    model.order.extend(first..first + 3);
    model.notes.push(format!(
        "a simple parallel-jaw gripper attached to `{}` (the scene's [arm.attached_gripper])",
        model.links[link].name
    ));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_arm() -> Model {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/arm.urdf");
        Model::from_file(&path).unwrap()
    }

    #[test]
    fn the_default_grippers_fingers_are_one_a_side() {
        let m = default_arm();
        let driver = m.joint("finger_left_joint").unwrap();
        let mut q = vec![0.0; m.joints.len()];
        q[driver] = 0.03;
        let q = m.resolve_mimics(&q);
        let sides = finger_sides(&m, driver, &q);
        let names: Vec<(&str, usize)> = sides
            .iter()
            .map(|&(l, s)| (m.links[l].name.as_str(), s))
            .collect();
        assert_eq!(names, vec![("finger_left", 0), ("finger_right", 1)]);
    }

    #[test]
    fn the_default_gripper_opens_outward_and_closes_across_its_pads() {
        let m = default_arm();
        let driver = m.joint("finger_left_joint").unwrap();
        let g = Geometry::of(&m, driver, &[], &vec![0.0; m.joints.len()]).unwrap();
        // Each finger slides 0 to 3 cm outwards: open at 3 cm.
        assert_eq!((g.fingers[0].open, g.fingers[0].closed), (0.03, 0.0));
        // The fingers point along the hand's +x and close along its y.
        assert!(g.approach.x > 0.99, "{:?}", g.approach);
        assert!(g.closing.y.abs() > 0.99, "{:?}", g.closing);
        // Open, the pads are 2 × 3 cm further apart than closed.
        let travel = g.gap_open_m - g.gap_closed_m;
        assert!((travel - 0.06).abs() < 1e-6, "{travel}");
        assert!(g.gap_open_m > 0.04, "{}", g.gap_open_m);
    }
}
