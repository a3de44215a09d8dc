//! Where the twin's geometry meets rapier: poses and vectors in rapier's types (f32, glam), URDF
//! shapes as rapier's, and a link's rotational inertia from its collision geometry. The rest of
//! `sim/` sees nalgebra's f64 types; the URDF reader ([`super::urdf`]) knows nothing of rapier
//! and is handed [`from_geometry`] through its load options ([`super::urdf::GeometryInertia`]).
//!
//! The inertia is for `[physics] inertia = "from-geometry"` (MuJoCo's `inertiafromgeom` does the like): every collision shape of the link
//! (boxes, cylinders, spheres, capsules, and meshes as their convex hulls, as the twin collides
//! them) at uniform density, scaled to the mass the URDF gives, about the centre of mass and in
//! the inertial frame the URDF gives. The mass and the centre of mass stay the file's; only the
//! inertia tensor comes from the shapes. The shapes' mass properties are parry's (f32).

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use rapier3d::dynamics::MassProperties;
use rapier3d::geometry::SharedShape;
use rapier3d::glamx::{Quat, Vec3};
use rapier3d::math::Pose;

use super::mesh::MeshError;
use super::urdf::{GeometryInertia, Placed, Shape};

/// The twin's inertia from collision shapes ([`from_geometry`]), for
/// [`super::urdf::LoadOptions::geometry_inertia`].
pub const TWIN_INERTIA: GeometryInertia = GeometryInertia(from_geometry);

/// A vector as rapier's (f32).
pub(crate) fn v3(v: nalgebra::Vector3<f64>) -> Vec3 {
    Vec3::new(v.x as f32, v.y as f32, v.z as f32)
}

/// A pose as rapier's (f32, glam).
pub(crate) fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        v3(iso.translation.vector),
        Quat::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

/// A rapier pose as nalgebra's (f64).
pub(crate) fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r.w as f64, r.x as f64, r.y as f64, r.z as f64,
        )),
    )
}

/// The shape of one URDF collision and its pose in the link's frame, as rapier takes it (URDF
/// cylinders lie along z, rapier's along y); for a mesh whose vertices cannot be read or span no
/// volume, why.
pub(crate) fn rapier_shape(c: &Placed) -> Result<(SharedShape, Isometry3<f64>), MeshError> {
    let turn_z_to_y = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
    );
    Ok(match &c.shape {
        Shape::Box(s) => (
            SharedShape::cuboid(s[0] as f32 / 2.0, s[1] as f32 / 2.0, s[2] as f32 / 2.0),
            c.pose,
        ),
        Shape::Cylinder { radius, length } => (
            SharedShape::cylinder(*length as f32 / 2.0, *radius as f32),
            c.pose * turn_z_to_y,
        ),
        Shape::Capsule { radius, length } => (
            SharedShape::capsule_z(*length as f32 / 2.0, *radius as f32),
            c.pose,
        ),
        Shape::Sphere(r) => (SharedShape::ball(*r as f32), c.pose),
        Shape::Mesh { path, scale } => {
            let v = super::mesh::vertices(path, *scale)?;
            let pts: Vec<Vec3> = v
                .iter()
                .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
                .collect();
            let hull = SharedShape::convex_hull(&pts).ok_or_else(|| MeshError::NoVolume {
                path: path.clone(),
                vertices: pts.len(),
            })?;
            (hull, c.pose)
        }
    })
}

/// The inertia (kg·m², in the frame `inertial`, about its origin) of the shapes `collisions` at
/// uniform density with total mass `mass`; `None` when they have no volume.
pub fn from_geometry(
    collisions: &[Placed],
    mass: f64,
    inertial: &Isometry3<f64>,
) -> Option<Matrix3<f64>> {
    let mut total: Option<MassProperties> = None;
    for c in collisions {
        let (shape, pose) = rapier_shape(c).ok()?;
        let mp = shape.mass_properties(1.0).transform_by(&to_pose(&pose));
        total = Some(match total {
            Some(t) => t + mp,
            None => mp,
        });
    }
    let t = total?;
    let volume = t.mass() as f64;
    if !(volume.is_finite() && volume > 0.0) {
        return None;
    }
    let m = t.reconstruct_inertia_matrix();
    let cols = [m.x_axis, m.y_axis, m.z_axis];
    let i_com = Matrix3::from_fn(|r, c| cols[c][r] as f64) * (mass / volume);
    // About the URDF's centre of mass (parallel axes), then in its inertial frame.
    let com = Vector3::new(
        t.local_com.x as f64,
        t.local_com.y as f64,
        t.local_com.z as f64,
    );
    let d = com - inertial.translation.vector;
    let i_p = i_com + (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * mass;
    let r = inertial.rotation.to_rotation_matrix();
    Some(r.matrix().transpose() * i_p * r.matrix())
}
