//! The ROS 2 messages teletwin speaks, as ROS 2 lays them out in CDR (field order and types of
//! the `.msg` definitions): `builtin_interfaces/Time`, `std_msgs/Header`, `std_msgs/String`,
//! `std_msgs/Float64MultiArray` (with its layout), `std_msgs/Bool`, `sensor_msgs/JointState`,
//! `sensor_msgs/CompressedImage`, `sensor_msgs/Image`, `geometry_msgs/PoseStamped`.

use ros2_client::Message;
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// `t` seconds (≥ 0; a negative or non-finite time is 0).
    pub fn from_secs(t: f64) -> Self {
        if !(t.is_finite() && t > 0.0) {
            return Time::default();
        }
        let sec = t.floor();
        Time {
            sec: sec.min(i32::MAX as f64) as i32,
            nanosec: (((t - sec) * 1e9) as u32).min(999_999_999),
        }
    }

    /// In seconds.
    pub fn secs(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// When.
    pub stamp: Time,
    /// The frame.
    pub frame_id: String,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}
impl Message for StringMsg {}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    /// The dimension's label.
    pub label: String,
    /// Its size.
    pub size: u32,
    /// Its stride.
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    /// The dimensions.
    pub dim: Vec<MultiArrayDimension>,
    /// Padding elements at the front of `data`.
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray`: what a ros2_control forward position controller takes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Float64MultiArray {
    /// The layout (empty for a plain vector).
    pub layout: MultiArrayLayout,
    /// The values.
    pub data: Vec<f64>,
}
impl Message for Float64MultiArray {}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}
impl Message for PoseStamped {}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad or m.
    pub position: Vec<f64>,
    /// Velocities.
    pub velocity: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
}
impl Message for JointState {}

/// `std_msgs/msg/Bool`: a contact signal, for one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Bool {
    /// The value.
    pub data: bool,
}
impl Message for Bool {}

/// `sensor_msgs/msg/CompressedImage`: a camera's frame as JPEG or PNG.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and the camera's frame.
    pub header: Header,
    /// `jpeg` or `png` (image_transport writes e.g. `rgb8; jpeg compressed bgr8`).
    pub format: String,
    /// The compressed bytes.
    pub data: Vec<u8>,
}
impl Message for CompressedImage {}

/// `sensor_msgs/msg/Image`: a camera's frame, uncompressed.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Image {
    /// Stamp and the camera's frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, ...).
    pub encoding: String,
    /// Whether multi-byte values are big-endian.
    pub is_bigendian: u8,
    /// Bytes a row.
    pub step: u32,
    /// The pixels, `step × height` bytes.
    pub data: Vec<u8>,
}
impl Message for Image {}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Left edge, pixels.
    pub x_offset: u32,
    /// Top edge, pixels.
    pub y_offset: u32,
    /// Height (0: the whole image).
    pub height: u32,
    /// Width (0: the whole image).
    pub width: u32,
    /// Whether to rectify the region.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: a pinhole camera's calibration (`k`, `p` row-major).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and the camera's optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `plumb_bob` and the like (empty: no distortion given).
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix (3×3).
    pub k: [f64; 9],
    /// Rectification (3×3).
    pub r: [f64; 9],
    /// Projection (3×4).
    pub p: [f64; 12],
    /// Binning, horizontal.
    pub binning_x: u32,
    /// Binning, vertical.
    pub binning_y: u32,
    /// The region of interest.
    pub roi: RegionOfInterest,
}
impl Message for CameraInfo {}

impl CameraInfo {
    /// An ideal pinhole camera of `width` × `height` pixels and vertical field of view
    /// `fov_y_deg`, square pixels, the principal point in the middle, no distortion.
    pub fn pinhole(width: u32, height: u32, fov_y_deg: f64, frame_id: &str) -> Self {
        let f = 0.5 * height as f64 / (0.5 * fov_y_deg.to_radians()).tan();
        let (cx, cy) = (0.5 * width as f64, 0.5 * height as f64);
        CameraInfo {
            header: Header {
                stamp: Time::default(),
                frame_id: frame_id.into(),
            },
            height,
            width,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_split_into_seconds_and_nanoseconds() {
        let t = Time::from_secs(12.25);
        assert_eq!((t.sec, t.nanosec), (12, 250_000_000));
        assert!((t.secs() - 12.25).abs() < 1e-9);
        assert_eq!(Time::from_secs(f64::NAN), Time::default());
        assert_eq!(Time::from_secs(-3.0), Time::default());
    }

    #[test]
    fn a_pinhole_camera_has_its_focal_length_from_the_field_of_view() {
        // 90° vertically over 480 rows: f = 240 px.
        let c = CameraInfo::pinhole(640, 480, 90.0, "camera");
        assert!((c.k[0] - 240.0).abs() < 1e-9 && (c.k[4] - 240.0).abs() < 1e-9);
        assert_eq!((c.k[2], c.k[5], c.k[8]), (320.0, 240.0, 1.0));
        assert_eq!(
            (c.p[0], c.p[2], c.p[6], c.p[10]),
            (c.k[0], 320.0, 240.0, 1.0)
        );
    }
}
