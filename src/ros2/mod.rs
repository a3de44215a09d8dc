//! teletwin on a ROS 2 graph, without a ROS installation: the ROS 2 client library over RustDDS,
//! the standard message types laid out as ROS 2 sends them (CDR, type names
//! `pkg::msg::dds_::Name_`, topics under `rt/`), so that any ROS 2 node — or any DDS
//! implementation given the ROS 2 names, as the tests give Cyclone DDS — talks to it.
//!
//! [`RobotNode`] is the twin as a ROS 2 robot: it publishes `/joint_states` (every arm and
//! gripper joint by its URDF name, best effort, keep last, as sensor data goes) and
//! `/robot_description` (the URDF text, reliable and transient local, as robot_state_publisher
//! does, so a late subscriber still gets it), the object's pose and a contact signal
//! (`/contact`, `std_msgs/msg/Bool`, when it changes), and takes position commands on a ros2_control
//! forward position controller's topic (`/forward_position_controller/commands`,
//! `std_msgs/msg/Float64MultiArray`, one value per servoed joint in the scene's order). A
//! command of the wrong length or with a value that is not finite is refused and counted, never
//! applied.
//!
//! DDS without SROS2 authenticates nothing: anyone who reaches the graph's domain can command
//! the arm. Keep the domain on this machine (`ROS_DOMAIN_ID`, and a network the graph does not
//! leave), or use the datagram link, which is authenticated.

pub mod client;
pub mod msg;

use std::collections::BTreeMap;

use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
};

use msg::{Float64MultiArray, Header, JointState, PoseStamped, StringMsg, Time};

/// Errors of the ROS 2 side.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Ros2Error {
    /// The DDS participant, node, topic, reader or writer could not be made.
    #[error("ROS 2: creating the {what}: {message}")]
    Create {
        /// What was being made.
        what: &'static str,
        /// RustDDS's message.
        message: String,
    },
    /// A name is not a valid ROS 2 name.
    #[error("ROS 2: `{name}` is not a valid ROS 2 name: {message}")]
    Name {
        /// The name.
        name: String,
        /// Why.
        message: String,
    },
    /// `ROS_DOMAIN_ID` is not a domain.
    #[error("ROS_DOMAIN_ID `{0}` is not a domain id (0-232)")]
    Domain(String),
}

/// The topics a [`RobotNode`] uses (defaults: ROS 2's usual names).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    /// Namespace of the node and its topics (`/`: none).
    pub namespace: String,
    /// The joint states it publishes.
    pub joint_states: String,
    /// The URDF it publishes.
    pub robot_description: String,
    /// The position commands it takes (a forward position controller's).
    pub commands: String,
    /// The pick object's pose it publishes (in the world frame).
    pub object_pose: String,
    /// The gripper's position commands (a forward position controller of its own, one value:
    /// the gripper joint's position).
    pub gripper_commands: String,
    /// The camera's JPEG frames (`sensor_msgs/msg/CompressedImage`).
    pub camera: String,
    /// The camera's uncompressed frames (`sensor_msgs/msg/Image`, rgb8 / bgr8 / rgba8 / bgra8).
    pub camera_raw: String,
    /// The camera's calibration (`sensor_msgs/msg/CameraInfo`).
    pub camera_info: String,
    /// A contact signal (`std_msgs/msg/Bool`: true while the hand touches something), read when
    /// the robot has one.
    pub contact: String,
}

impl Topics {
    /// The full ROS 2 name of the topic `name` (one of these) in the namespace.
    pub fn full(&self, name: &str) -> String {
        join(&self.namespace, name)
    }
}

/// `name` (relative, may hold slashes) in `namespace`.
fn join(namespace: &str, name: &str) -> String {
    format!(
        "{}/{}",
        namespace.trim_end_matches('/'),
        name.trim_start_matches('/')
    )
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            namespace: "/".into(),
            joint_states: "joint_states".into(),
            robot_description: "robot_description".into(),
            commands: "forward_position_controller/commands".into(),
            object_pose: "object_pose".into(),
            gripper_commands: "gripper_controller/commands".into(),
            camera: "camera/image_raw/compressed".into(),
            camera_raw: "camera/image_raw".into(),
            camera_info: "camera/camera_info".into(),
            contact: "contact".into(),
        }
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Refused {
    /// Not one value per servoed joint.
    Length,
    /// A value that is not finite.
    NotFinite,
    /// The message could not be read (RustDDS could not decode it).
    Malformed,
}

impl Refused {
    /// As the reports name it.
    pub fn name(self) -> &'static str {
        match self {
            Refused::Length => "length",
            Refused::NotFinite => "not finite",
            Refused::Malformed => "malformed",
        }
    }
}

/// Where the node may be discovered: this machine only (the default), or the networks of its
/// interfaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Discovery {
    /// The loopback interface only.
    Localhost,
    /// Every interface.
    Subnet,
}

/// Which ROS 2 graph a node joins: its DDS domain and how far it may be discovered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Graph {
    /// The DDS domain (`ROS_DOMAIN_ID`).
    pub domain: u16,
    /// Where it may be discovered.
    pub discovery: Discovery,
}

impl Graph {
    /// The graph the environment names, as ROS 2 reads it ([`domain_from_env`],
    /// [`discovery_from_env`]).
    pub fn from_env() -> Result<Self, Ros2Error> {
        Ok(Graph {
            domain: domain_from_env()?,
            discovery: discovery_from_env(),
        })
    }
}

/// The discovery range `ROS_AUTOMATIC_DISCOVERY_RANGE` names, as ROS 2 (Iron and later) reads
/// it: `SUBNET` opens it to the interfaces' networks; anything else, or nothing, keeps it on this
/// machine (teletwin's default, since DDS without SROS2 authenticates no one).
pub fn discovery_from_env() -> Discovery {
    match std::env::var("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref() {
        Ok("SUBNET") => Discovery::Subnet,
        _ => Discovery::Localhost,
    }
}

/// The DDS domain of `ROS_DOMAIN_ID` (0 when it is not set), as ROS 2 reads it.
pub fn domain_from_env() -> Result<u16, Ros2Error> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(v) if v.trim().is_empty() => Ok(0),
        Ok(v) => v
            .trim()
            .parse::<u16>()
            .ok()
            .filter(|d| *d <= 232)
            .ok_or(Ros2Error::Domain(crate::text::excerpt(&v))),
    }
}

/// The twin as a ROS 2 robot (see the module docs).
pub struct RobotNode {
    // Kept alive: dropping them ends the node and its participant.
    _context: Context,
    node: Node,
    joint_states: Publisher<JointState>,
    object_pose: Publisher<PoseStamped>,
    contact: Publisher<msg::Bool>,
    description: Publisher<StringMsg>,
    commands: Subscription<Float64MultiArray>,
    gripper_commands: Subscription<Float64MultiArray>,
    urdf: String,
    servoed: usize,
    published: u64,
    accepted: u64,
    refused: BTreeMap<Refused, u64>,
}

pub(crate) fn create<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> Ros2Error {
    move |e| Ros2Error::Create {
        what,
        message: format!("{e:?}"),
    }
}

/// The topic `name` (relative, may hold slashes) in `namespace`, as a full ROS 2 name.
pub(crate) fn topic_name(namespace: &str, name: &str) -> Result<Name, Ros2Error> {
    let full = join(namespace, name);
    Name::parse(&full).map_err(|e| Ros2Error::Name {
        name: crate::text::excerpt(&full),
        message: format!("{e:?}"),
    })
}

/// The topic `name` in `namespace` of type `(package, type)` with `qos`.
pub(crate) fn topic(
    node: &mut Node,
    namespace: &str,
    name: &str,
    (package, type_name): (&str, &str),
    qos: &QosProfile,
) -> Result<ros2_client::dds::rustdds::Topic, Ros2Error> {
    node.create_topic(
        &topic_name(namespace, name)?,
        MessageTypeName::new(package, type_name),
        qos,
    )
    .map_err(|e| Ros2Error::Create {
        what: "topic",
        message: format!("{name}: {e:?}"),
    })
}

/// A writer of `M` on the topic `name` (see [`topic`]).
pub(crate) fn publisher<M: ros2_client::Message>(
    node: &mut Node,
    namespace: &str,
    name: &str,
    type_name: (&str, &str),
    qos: &QosProfile,
) -> Result<Publisher<M>, Ros2Error> {
    let t = topic(node, namespace, name, type_name, qos)?;
    node.create_publisher::<M>(&t, Some(qos.clone()))
        .map_err(|e| Ros2Error::Create {
            what: "writer",
            message: format!("{name}: {e:?}"),
        })
}

/// A camera on the graph: its JPEG frames and, with each, its calibration.
pub struct CameraOut {
    image: Publisher<msg::CompressedImage>,
    info: Publisher<msg::CameraInfo>,
    calibration: msg::CameraInfo,
}

impl CameraOut {
    /// Publish the JPEG `jpeg` taken at `t` seconds, and the calibration stamped the same.
    /// Whether it was written.
    pub fn publish(&mut self, t: f64, jpeg: Vec<u8>) -> bool {
        let header = Header {
            stamp: Time::from_secs(t),
            frame_id: self.calibration.header.frame_id.clone(),
        };
        self.calibration.header.stamp = header.stamp;
        let _ = self.info.publish(self.calibration.clone());
        self.image
            .publish(msg::CompressedImage {
                header,
                format: "jpeg".into(),
                data: jpeg,
            })
            .is_ok()
    }
}

/// The quality of service ROS 2 users expect of each kind of topic.
pub(crate) mod qos {
    use ros2_client::qos::{Durability, History, WhenFull};
    use ros2_client::QosProfile;

    /// Sensor data (joint states, images): best effort, keep the last 5.
    pub fn sensor() -> QosProfile {
        QosProfile::publisher_default()
            .reliability_best_effort()
            .history(History::KeepLast { depth: 5 })
    }

    /// What a late subscriber must still get (the description): reliable, transient local,
    /// the last one kept.
    pub fn latched() -> QosProfile {
        QosProfile::publisher_default()
            .reliability_reliable(WhenFull::DEFAULT)
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 })
    }

    /// Commands: reliable, keep the last 10.
    pub fn reliable() -> QosProfile {
        QosProfile::publisher_default()
            .reliability_reliable(WhenFull::DEFAULT)
            .history(History::KeepLast { depth: 10 })
    }
}

/// A DDS participant on `graph` and a node `name` in `namespace` on it; its spinner (which
/// keeps the node's view of who is matched, [`ros2_client::Publisher::get_subscription_count`])
/// runs on a thread of its own until the node is dropped.
pub(crate) fn open_node(
    name: &str,
    graph: Graph,
    namespace: &str,
) -> Result<(Context, Node), Ros2Error> {
    let mut participant = ros2_client::dds::rustdds::DomainParticipantBuilder::new(graph.domain);
    if graph.discovery == Discovery::Localhost {
        // Announce and multicast on the loopback interface only, as ROS 2's
        // ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST does.
        participant = participant.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
    }
    let participant = participant.build().map_err(create("DDS participant"))?;
    let context = Context::from_domain_participant(participant).map_err(create("ROS 2 context"))?;
    let node_name = NodeName::new(namespace, name).map_err(|e| Ros2Error::Name {
        name: name.to_string(),
        message: format!("{e:?}"),
    })?;
    let mut node = context
        .new_node(node_name, NodeOptions::new())
        .map_err(create("node"))?;
    let spinner = node.spinner().map_err(create("node's spinner"))?;
    std::thread::Builder::new()
        .name(format!("ros2-{name}"))
        .spawn(move || {
            // Ends when the node is dropped; an error ends only the matching counts.
            let _ = futures::executor::block_on(spinner.spin());
        })
        .map_err(create("node's spinner thread"))?;
    Ok((context, node))
}

/// A reader of `M` on the topic `name` (see [`topic`]).
pub(crate) fn subscription<M: 'static + serde::de::DeserializeOwned>(
    node: &mut Node,
    namespace: &str,
    name: &str,
    type_name: (&str, &str),
    qos: &QosProfile,
) -> Result<Subscription<M>, Ros2Error> {
    let t = topic(node, namespace, name, type_name, qos)?;
    node.create_subscription::<M>(&t, Some(qos.clone()))
        .map_err(|e| Ros2Error::Create {
            what: "reader",
            message: format!("{name}: {e:?}"),
        })
}

impl RobotNode {
    /// A node `name` on `graph` with `topics`, for a robot whose URDF text is `urdf` and that
    /// has `servoed` position-commanded joints. Publishes the description at once.
    pub fn new(
        name: &str,
        graph: Graph,
        topics: &Topics,
        urdf: String,
        servoed: usize,
    ) -> Result<Self, Ros2Error> {
        let (context, mut node) = open_node(name, graph, &topics.namespace)?;
        let (sensor, latched, reliable) = (qos::sensor(), qos::latched(), qos::reliable());
        let ns = &topics.namespace;
        let joint_states = publisher(
            &mut node,
            ns,
            &topics.joint_states,
            ("sensor_msgs", "JointState"),
            &sensor,
        )?;
        let object_pose = publisher(
            &mut node,
            ns,
            &topics.object_pose,
            ("geometry_msgs", "PoseStamped"),
            &sensor,
        )?;
        let contact = publisher(
            &mut node,
            ns,
            &topics.contact,
            ("std_msgs", "Bool"),
            &reliable,
        )?;
        let description = publisher(
            &mut node,
            ns,
            &topics.robot_description,
            ("std_msgs", "String"),
            &latched,
        )?;
        let commands = subscription(
            &mut node,
            ns,
            &topics.commands,
            ("std_msgs", "Float64MultiArray"),
            &reliable,
        )?;
        let gripper_commands = subscription(
            &mut node,
            ns,
            &topics.gripper_commands,
            ("std_msgs", "Float64MultiArray"),
            &reliable,
        )?;
        let me = RobotNode {
            _context: context,
            node,
            joint_states,
            object_pose,
            contact,
            description,
            commands,
            gripper_commands,
            urdf,
            servoed,
            published: 0,
            accepted: 0,
            refused: BTreeMap::new(),
        };
        me.publish_description();
        Ok(me)
    }

    /// Publish the description again (transient local keeps the last for late subscribers).
    pub fn publish_description(&self) {
        // A sample that cannot be written now is written again by the next call; DDS keeps the
        // last one for subscribers that join later.
        let _ = self.description.publish(StringMsg {
            data: self.urdf.clone(),
        });
    }

    /// Publish the joints `names` at `positions` (and `velocities`), stamped `t` seconds.
    pub fn publish_joint_states(
        &mut self,
        t: f64,
        names: &[String],
        positions: &[f64],
        velocities: &[f64],
    ) {
        let m = JointState {
            header: Header {
                stamp: Time::from_secs(t),
                frame_id: String::new(),
            },
            name: names.to_vec(),
            position: positions.to_vec(),
            velocity: velocities.to_vec(),
            effort: Vec::new(),
        };
        if self.joint_states.publish(m).is_ok() {
            self.published += 1;
        }
    }

    /// Publish the object's pose at `t` seconds: position (m) and orientation (x, y, z, w) in the
    /// world frame (`world`).
    pub fn publish_object_pose(&mut self, t: f64, position: [f64; 3], orientation: [f64; 4]) {
        let [x, y, z] = position;
        let [qx, qy, qz, qw] = orientation;
        let _ = self.object_pose.publish(PoseStamped {
            header: Header {
                stamp: Time::from_secs(t),
                frame_id: "world".into(),
            },
            pose: msg::Pose {
                position: msg::Point { x, y, z },
                orientation: msg::Quaternion {
                    x: qx,
                    y: qy,
                    z: qz,
                    w: qw,
                },
            },
        });
    }

    /// Writers of the camera's JPEG frames and its calibration, to hand to the thread that
    /// renders them.
    pub fn camera(
        &mut self,
        topics: &Topics,
        info: msg::CameraInfo,
    ) -> Result<CameraOut, Ros2Error> {
        let ns = &topics.namespace;
        let sensor = qos::sensor();
        Ok(CameraOut {
            image: publisher(
                &mut self.node,
                ns,
                &topics.camera,
                ("sensor_msgs", "CompressedImage"),
                &sensor,
            )?,
            info: publisher(
                &mut self.node,
                ns,
                &topics.camera_info,
                ("sensor_msgs", "CameraInfo"),
                &sensor,
            )?,
            calibration: info,
        })
    }

    /// Publish whether the hand touches something (the contact signal).
    pub fn publish_contact(&mut self, touching: bool) {
        let _ = self.contact.publish(msg::Bool { data: touching });
    }

    /// The newest valid command received since the last call, if any: one finite value per
    /// servoed joint. Commands that are not are refused and counted.
    pub fn take_command(&mut self) -> Option<Vec<f64>> {
        let mut newest = None;
        loop {
            match self.commands.take() {
                Ok(Some((m, _))) => match self.check(&m.data) {
                    Ok(()) => {
                        self.accepted += 1;
                        newest = Some(m.data);
                    }
                    Err(r) => *self.refused.entry(r).or_default() += 1,
                },
                Ok(None) => break,
                Err(_) => *self.refused.entry(Refused::Malformed).or_default() += 1,
            }
        }
        newest
    }

    /// The newest valid gripper command received since the last call, if any: one finite value.
    pub fn take_gripper_command(&mut self) -> Option<f64> {
        let mut newest = None;
        loop {
            match self.gripper_commands.take() {
                Ok(Some((m, _))) => match check(&m.data, 1) {
                    Ok(()) => {
                        self.accepted += 1;
                        newest = Some(m.data[0]);
                    }
                    Err(r) => *self.refused.entry(r).or_default() += 1,
                },
                Ok(None) => break,
                Err(_) => *self.refused.entry(Refused::Malformed).or_default() += 1,
            }
        }
        newest
    }

    fn check(&self, data: &[f64]) -> Result<(), Refused> {
        check(data, self.servoed)
    }

    /// Joint state messages published.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// Commands applied (valid ones).
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Commands refused, by reason.
    pub fn refused(&self) -> &BTreeMap<Refused, u64> {
        &self.refused
    }
}

/// A position command: `n` values, each finite.
fn check(data: &[f64], n: usize) -> Result<(), Refused> {
    if data.len() != n {
        return Err(Refused::Length);
    }
    if data.iter().any(|v| !v.is_finite()) {
        return Err(Refused::NotFinite);
    }
    Ok(())
}
