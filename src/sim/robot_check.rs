//! `teletwin robot check`: what the twin makes of an unseen URDF, every finding at once, each
//! with its element and line and what to change.
//!
//! [`check`] loads the file as a scene would, strictly first and then with each inertia repair
//! (`balance`, `from-geometry`), and says which passes; on the loaded model it lays out the joint
//! tree, the limits a servo cannot work with (no effort, no velocity, a range of zero), the links
//! loading noted (massless frames, repaired inertias), the meshes and where they were found, the
//! gripper it detects (the movable leaf joints under one link, the ones that mimic them), the
//! arm chain the twin would servo (the movable joints from the root to the gripper's link, or
//! the longest chain without one), and every movable joint that would **hang free** (neither in
//! the chain, nor the gripper's driver, nor mimicking a driven joint): the twin drives only the
//! arm chain and one gripper joint, so such a joint swings under gravity and contact.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::urdf::{InertiaRepair, JointKind, LoadOptions, Model, Shape, UrdfError};

/// How much a finding matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// The twin cannot use the file until it is changed.
    Error,
    /// The twin would use it, but not as its author means (a joint hanging free, a servo that
    /// cannot move).
    Warning,
    /// What the twin makes of it.
    Note,
}

/// One finding: what, where (the element and its line, where there is one) and the fix.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// How much it matters.
    pub severity: Severity,
    /// The element and its line (`line 12, joint \`elbow\``), if it has one.
    pub place: Option<String>,
    /// What was found.
    pub what: String,
    /// What to change, if anything.
    pub fix: Option<String>,
}

/// The gripper the check detects.
#[derive(Debug, Clone, PartialEq)]
pub struct Gripper {
    /// The link its fingers hang from.
    pub link: String,
    /// The joint a scene's `gripper_joint` names (the first finger that mimics none).
    pub joint: String,
    /// Its kind (a prismatic finger moves metres, a revolute one radians).
    pub kind: JointKind,
    /// Its range.
    pub limits: (f64, f64),
    /// The joints that mimic it (driven with it).
    pub followers: Vec<String>,
    /// Other finger joints under the same link that mimic nothing (they would hang free).
    pub undriven: Vec<String>,
}

/// What [`check`] found.
#[derive(Debug, Clone)]
pub struct Report {
    /// The file.
    pub path: PathBuf,
    /// The inertia handling it loads with (None: it does not load).
    pub loads_with: Option<InertiaRepair>,
    /// Every finding, errors first.
    pub findings: Vec<Finding>,
    /// The arm chain the twin would servo, root outwards.
    pub chain: Vec<String>,
    /// The gripper detected.
    pub gripper: Option<Gripper>,
    /// Movable joints that would hang free.
    pub free: Vec<String>,
}

impl Report {
    /// Whether nothing stops the twin from using the file.
    pub fn usable(&self) -> bool {
        self.loads_with.is_some() && !self.findings.iter().any(|f| f.severity == Severity::Error)
    }

    /// The scene's `[arm]` lines for what was detected (home in the middle of each joint's
    /// range, to be refined), as a starting point.
    pub fn arm_table(&self, model: &Model) -> String {
        let mut s = String::from("[arm]\n");
        s.push_str(&format!("urdf = {:?}\n", self.path.display().to_string()));
        let quoted: Vec<String> = self.chain.iter().map(|j| format!("{j:?}")).collect();
        s.push_str(&format!("joints = [{}]\n", quoted.join(", ")));
        let home: Vec<String> = self
            .chain
            .iter()
            .filter_map(|j| model.joint(j))
            .map(|j| {
                let (lo, hi) = model.joints[j].limits;
                let mid = if lo.is_finite() && hi.is_finite() {
                    0.5 * (lo + hi)
                } else {
                    0.0
                };
                format!("{mid:.3}")
            })
            .collect();
        s.push_str(&format!(
            "home_rad = [{}]  # mid-range: a start, not a pose that does the task\n",
            home.join(", ")
        ));
        if let Some(g) = &self.gripper {
            let unit = match g.kind {
                JointKind::Prismatic => "m",
                _ => "rad",
            };
            // The open end measured on the fingers' shapes where they have some (the end where
            // they are farthest apart); the range's upper end otherwise.
            let (open, closed) = model
                .joint(&g.joint)
                .and_then(|d| {
                    let others: Vec<usize> =
                        g.undriven.iter().filter_map(|n| model.joint(n)).collect();
                    let q = vec![0.0; model.joints.len()];
                    super::gripper::Geometry::of(model, d, &others, &q).ok()
                })
                .map(|geo| (geo.fingers[0].open, geo.fingers[0].closed))
                .unwrap_or((g.limits.1, g.limits.0));
            s.push_str(&format!("gripper_joint = {:?}\n", g.joint));
            s.push_str(&format!(
                "gripper_open = {open:.4}  # {unit}: this joint's own unit\n"
            ));
            s.push_str(&format!("gripper_closed = {closed:.4}  # {unit}\n"));
        }
        s.push_str("# or let `teletwin robot init URDF` write a whole scene that does the task\n");
        s
    }
}

/// Check the URDF at `path` read with `opts` (its package folders; the inertia handling is
/// tried in turn, see the module docs).
pub fn check(path: &Path, opts: &LoadOptions) -> (Report, Option<Model>) {
    let mut report = Report {
        path: path.to_path_buf(),
        loads_with: None,
        findings: Vec::new(),
        chain: Vec::new(),
        gripper: None,
        free: Vec::new(),
    };
    let load = |repair| {
        Model::load(
            path,
            &LoadOptions {
                inertia: repair,
                geometry_inertia: Some(super::shapes::TWIN_INERTIA),
                ..opts.clone()
            },
        )
    };
    let (mut strict_error, mut model) = (None, None);
    let mut repair_errors: Vec<(InertiaRepair, UrdfError)> = Vec::new();
    match load(InertiaRepair::Strict) {
        Ok(m) => {
            report.loads_with = Some(InertiaRepair::Strict);
            model = Some(m);
        }
        Err(e) => {
            // An inertia a repair may pass; anything else no repair changes.
            if matches!(e, UrdfError::BadInertia { .. } | UrdfError::BadMass { .. }) {
                for repair in [InertiaRepair::Balance, InertiaRepair::FromGeometry] {
                    match load(repair) {
                        Ok(m) => {
                            report.loads_with = Some(repair);
                            model = Some(m);
                            break;
                        }
                        Err(e) => repair_errors.push((repair, e)),
                    }
                }
            }
            strict_error = Some(e);
        }
    }
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines = element_lines(&text);
    match (&strict_error, report.loads_with) {
        (Some(e), Some(repair)) => report.findings.push(Finding {
            severity: Severity::Warning,
            place: None,
            what: format!("strictly, it does not load: {e}"),
            fix: Some(format!(
                "it loads with the scene's `[physics] inertia = \"{}\"`",
                repair.name()
            )),
        }),
        (Some(e), None) => report.findings.push(Finding {
            severity: Severity::Error,
            place: None,
            what: e.to_string(),
            fix: Some(match e {
                UrdfError::BadInertia { .. } | UrdfError::BadMass { .. } => format!(
                    "no inertia repair passes either ({}): give the link an <inertial> with a \
                     positive mass and a physical inertia, or a <collision> shape to compute one \
                     from",
                    repair_errors
                        .iter()
                        .map(|(r, e)| format!("with `{}`: {e}", r.name()))
                        .collect::<Vec<_>>()
                        .join("; ")
                ),
                _ => "change what the message names".into(),
            }),
        }),
        _ => {}
    }
    let Some(m) = model else {
        return (report, None);
    };
    analyse(&m, &lines, &mut report);
    report.findings.sort_by_key(|f| f.severity);
    (report, Some(m))
}

/// The line of each `<link name>` and `<joint name>` (by `link NAME` / `joint NAME`).
fn element_lines(text: &str) -> HashMap<String, u32> {
    let mut lines = HashMap::new();
    let Ok(doc) = roxmltree::Document::parse(text) else {
        return lines;
    };
    for n in doc.descendants().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        if (tag == "link" || tag == "joint")
            && n.parent().is_some_and(|p| p.tag_name().name() == "robot")
        {
            if let Some(name) = n.attribute("name") {
                lines.insert(
                    format!("{tag} {name}"),
                    doc.text_pos_at(n.range().start).row,
                );
            }
        }
    }
    lines
}

fn place(lines: &HashMap<String, u32>, tag: &str, name: &str) -> Option<String> {
    Some(match lines.get(&format!("{tag} {name}")) {
        Some(line) => format!("line {line}, {tag} `{name}`"),
        None => format!("{tag} `{name}`"),
    })
}

fn movable(k: JointKind) -> bool {
    k != JointKind::Fixed
}

fn analyse(m: &Model, lines: &HashMap<String, u32>, report: &mut Report) {
    let count = |k| m.joints.iter().filter(|j| j.kind == k).count();
    report.findings.push(Finding {
        severity: Severity::Note,
        place: None,
        what: format!(
            "{} links, {} joints ({} revolute, {} continuous, {} prismatic, {} fixed); root `{}`",
            m.links.len(),
            m.joints.len(),
            count(JointKind::Revolute),
            count(JointKind::Continuous),
            count(JointKind::Prismatic),
            count(JointKind::Fixed),
            m.links[m.root].name
        ),
        fix: None,
    });
    for note in &m.notes {
        report.findings.push(Finding {
            severity: Severity::Note,
            place: None,
            what: note.clone(),
            fix: None,
        });
    }
    // Limits a servo cannot work with.
    for j in m
        .joints
        .iter()
        .filter(|j| movable(j.kind) && j.mimic.is_none())
    {
        let at = place(lines, "joint", &j.name);
        if j.effort <= 0.0 {
            report.findings.push(Finding {
                severity: Severity::Warning,
                place: at.clone(),
                what: "its effort limit is 0: a servo held to it cannot move the joint".into(),
                fix: Some("give <limit effort=…> the actuator's torque (N·m) or force (N)".into()),
            });
        }
        if j.velocity <= 0.0 {
            report.findings.push(Finding {
                severity: Severity::Warning,
                place: at.clone(),
                what: "its velocity limit is 0".into(),
                fix: Some("give <limit velocity=…> the actuator's speed".into()),
            });
        }
        if j.limits.0 == j.limits.1 {
            report.findings.push(Finding {
                severity: Severity::Warning,
                place: at,
                what: format!("its range is a single position ({})", j.limits.0),
                fix: Some("make it type=\"fixed\", or give it its range".into()),
            });
        }
    }
    // Meshes.
    let meshes: Vec<&PathBuf> = m
        .links
        .iter()
        .flat_map(|l| l.visuals.iter().chain(&l.collisions))
        .filter_map(|p| match &p.shape {
            Shape::Mesh { path, .. } => Some(path),
            _ => None,
        })
        .collect();
    if !meshes.is_empty() {
        let mut dirs: Vec<String> = meshes
            .iter()
            .filter_map(|p| p.parent().map(|d| d.display().to_string()))
            .collect();
        dirs.sort();
        dirs.dedup();
        report.findings.push(Finding {
            severity: Severity::Note,
            place: None,
            what: format!(
                "{} mesh references, every file found (in {})",
                meshes.len(),
                dirs.join(", ")
            ),
            fix: None,
        });
    }
    // The gripper: movable leaf joints grouped under their parent link, the deepest group.
    let depth = |mut link: usize| {
        let mut d = 0;
        while let Some(j) = m.joints.iter().find(|j| j.child == link) {
            d += 1;
            link = j.parent;
        }
        d
    };
    // Finger joints: movable, with at most finger tips (one more movable joint) below them.
    // Ordered by link, so that of two equal grippers (a two-armed robot's) the same is taken
    // every run.
    let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (ji, j) in m.joints.iter().enumerate() {
        let finger = matches!(j.kind, JointKind::Prismatic | JointKind::Revolute);
        if finger && movable_depth(m, j.child) <= 1 {
            groups.entry(j.parent).or_default().push(ji);
        }
    }
    let gripper_group = groups
        .iter()
        .filter(|(_, js)| {
            js.iter()
                .any(|&ji| m.joints[ji].kind == JointKind::Prismatic)
                || js.len() >= 2
        })
        .max_by_key(|(link, js)| (depth(**link), js.len()))
        .map(|(link, js)| (*link, js.clone()));
    let mut driven: Vec<usize> = Vec::new();
    if let Some((link, js)) = &gripper_group {
        let driver = js
            .iter()
            .copied()
            .find(|&ji| m.joints[ji].mimic.is_none())
            .unwrap_or(js[0]);
        let followers: Vec<String> = m
            .joints
            .iter()
            .filter(|j| j.mimic.is_some_and(|(o, _, _)| o == driver))
            .map(|j| j.name.clone())
            .collect();
        let undriven: Vec<usize> = js
            .iter()
            .copied()
            .filter(|&ji| ji != driver && m.joints[ji].mimic.is_none())
            .collect();
        let d = &m.joints[driver];
        driven.push(driver);
        for u in &undriven {
            report.findings.push(Finding {
                severity: Severity::Warning,
                place: place(lines, "joint", &m.joints[*u].name),
                what: format!(
                    "a finger beside `{}` that mimics nothing: the twin drives one gripper joint \
                     and those that mimic it, so this finger would hang free",
                    d.name
                ),
                fix: Some(format!(
                    "add <mimic joint=\"{}\" multiplier=\"1\"/> (−1 if it closes the other way)",
                    d.name
                )),
            });
        }
        report.gripper = Some(Gripper {
            link: m.links[*link].name.clone(),
            joint: d.name.clone(),
            kind: d.kind,
            limits: d.limits,
            followers,
            undriven: undriven.iter().map(|&u| m.joints[u].name.clone()).collect(),
        });
    }
    // The arm chain: root to the gripper's link, or the longest movable chain.
    let chain_to = |mut link: usize| {
        let mut chain = Vec::new();
        while let Some((ji, j)) = m.joints.iter().enumerate().find(|(_, j)| j.child == link) {
            if movable(j.kind) && j.mimic.is_none() {
                chain.push(ji);
            }
            link = j.parent;
        }
        chain.reverse();
        chain
    };
    let chain = match &gripper_group {
        Some((link, _)) => chain_to(*link),
        None => (0..m.links.len())
            .map(chain_to)
            .max_by_key(|c| c.len())
            .unwrap_or_default(),
    };
    if gripper_group.is_none() {
        report.findings.push(Finding {
            severity: Severity::Warning,
            place: None,
            what: "no gripper: no movable finger joints under one link".into(),
            fix: Some(
                "the task needs one: a scene names its `gripper_joint`; add a gripper to the URDF"
                    .into(),
            ),
        });
    }
    driven.extend(&chain);
    // What hangs free.
    for (ji, j) in m.joints.iter().enumerate() {
        if !movable(j.kind) || driven.contains(&ji) {
            continue;
        }
        if j.mimic.is_some_and(|(o, _, _)| driven.contains(&o)) {
            continue;
        }
        report.free.push(j.name.clone());
        let already = report
            .gripper
            .as_ref()
            .is_some_and(|g| g.undriven.contains(&j.name));
        if !already {
            report.findings.push(Finding {
                severity: Severity::Warning,
                place: place(lines, "joint", &j.name),
                what: "not in the arm chain, not the gripper's and mimicking neither: it would \
                       hang free"
                    .into(),
                fix: Some(
                    "make it type=\"fixed\", or <mimic> a driven joint, or drive it with its \
                     own scene"
                        .into(),
                ),
            });
        }
    }
    report.chain = chain.iter().map(|&ji| m.joints[ji].name.clone()).collect();
}

/// The most movable joints on a path down from `link`.
fn movable_depth(m: &Model, link: usize) -> usize {
    m.joints
        .iter()
        .filter(|j| j.parent == link)
        .map(|j| movable(j.kind) as usize + movable_depth(m, j.child))
        .max()
        .unwrap_or(0)
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{}", self.path.display())?;
        match self.loads_with {
            Some(r) => writeln!(f, "  loads ({})", r.name())?,
            None => writeln!(f, "  does not load")?,
        }
        if !self.chain.is_empty() {
            writeln!(
                f,
                "  the arm the twin would servo: {}",
                self.chain.join(" → ")
            )?;
        }
        if let Some(g) = &self.gripper {
            let unit = if g.kind == JointKind::Prismatic {
                "m"
            } else {
                "rad"
            };
            writeln!(
                f,
                "  gripper under `{}`: `{}` ({:?}, {} to {} {unit}){}",
                g.link,
                g.joint,
                g.kind,
                g.limits.0,
                g.limits.1,
                if g.followers.is_empty() {
                    String::new()
                } else {
                    format!(", with {} mimicking it", g.followers.join(", "))
                }
            )?;
        }
        if !self.free.is_empty() {
            writeln!(f, "  would hang free: {}", self.free.join(", "))?;
        }
        for x in &self.findings {
            let tag = match x.severity {
                Severity::Error => "error",
                Severity::Warning => "warning",
                Severity::Note => "note",
            };
            write!(f, "  {tag}: ")?;
            if let Some(p) = &x.place {
                write!(f, "{p}: ")?;
            }
            write!(f, "{}", x.what)?;
            if let Some(fix) = &x.fix {
                write!(f, "; {fix}")?;
            }
            writeln!(f)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn root() -> &'static Path {
        Path::new(env!("CARGO_MANIFEST_DIR"))
    }

    #[test]
    fn the_default_arm_has_its_chain_and_its_gripper_and_nothing_free() {
        let (r, m) = check(&root().join("robots/arm.urdf"), &LoadOptions::default());
        assert!(r.usable(), "{r}");
        assert_eq!(r.loads_with, Some(InertiaRepair::Strict));
        assert_eq!(
            r.chain,
            ["base_yaw", "shoulder_pitch", "elbow_pitch"],
            "{r}"
        );
        let g = r.gripper.as_ref().unwrap();
        assert_eq!(g.joint, "finger_left_joint");
        assert_eq!(g.followers, ["finger_right_joint"]);
        assert_eq!(g.kind, JointKind::Prismatic);
        assert!(r.free.is_empty(), "{r}");
        let table = r.arm_table(&m.unwrap());
        assert!(table.contains("gripper_open = 0.0300  # m"), "{table}");
    }

    #[test]
    fn a_second_finger_a_tip_and_a_spare_joint_are_named_with_their_lines() {
        let dir = tempfile::tempdir().unwrap();
        let link = |n: &str| {
            format!(
                "<link name=\"{n}\"><inertial><mass value=\"0.1\"/><inertia ixx=\"1e-4\" \
                 ixy=\"0\" ixz=\"0\" iyy=\"1e-4\" iyz=\"0\" izz=\"1e-4\"/></inertial></link>\n"
            )
        };
        let joint = |n: &str, kind: &str, p: &str, c: &str| {
            format!(
                "<joint name=\"{n}\" type=\"{kind}\"><parent link=\"{p}\"/><child link=\"{c}\"/>\
                 <axis xyz=\"0 0 1\"/><limit lower=\"-1\" upper=\"1\" effort=\"5\" \
                 velocity=\"1\"/></joint>\n"
            )
        };
        let mut urdf = String::from("<robot name=\"r\">\n");
        for n in ["base", "a", "b", "hand", "f1", "f2", "tip", "spare"] {
            urdf.push_str(&link(n));
        }
        urdf.push_str(&joint("j1", "revolute", "base", "a"));
        urdf.push_str(&joint("j2", "revolute", "a", "b"));
        urdf.push_str(&joint("wrist", "revolute", "b", "hand"));
        urdf.push_str(&joint("finger1", "revolute", "hand", "f1"));
        urdf.push_str(&joint("finger2", "revolute", "hand", "f2"));
        urdf.push_str(&joint("tip_joint", "revolute", "f1", "tip"));
        urdf.push_str(&joint("spare_joint", "revolute", "base", "spare"));
        urdf.push_str("</robot>\n");
        let path = dir.path().join("r.urdf");
        std::fs::write(&path, &urdf).unwrap();
        let (r, _) = check(&path, &LoadOptions::default());
        let text = r.to_string();
        assert_eq!(r.chain, ["j1", "j2", "wrist"], "{text}");
        let g = r.gripper.as_ref().unwrap();
        assert_eq!((g.link.as_str(), g.kind), ("hand", JointKind::Revolute));
        assert_eq!(g.undriven.len(), 1, "{text}");
        for free in ["tip_joint", "spare_joint"] {
            assert!(r.free.iter().any(|f| f == free), "{free}: {text}");
        }
        // Each named at its line, with what to change.
        let line = |name: &str| {
            urdf.lines()
                .position(|l| l.contains(&format!("<joint name=\"{name}\"")))
                .unwrap()
                + 1
        };
        assert!(
            text.contains(&format!(
                "line {}, joint `spare_joint`",
                line("spare_joint")
            )),
            "{text}"
        );
        assert!(text.contains("<mimic joint="), "{text}");
        assert!(text.contains("hang free"), "{text}");
        assert!(r.usable());
    }

    #[test]
    fn a_massive_frame_without_inertia_or_shape_loads_with_a_repair_and_is_noted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera_frame.urdf");
        std::fs::write(
            &path,
            "<robot name=\"r\"><link name=\"base\"/><link name=\"cam\"><inertial><mass \
             value=\"0.2\"/><inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" \
             izz=\"0\"/></inertial></link><joint name=\"j\" type=\"fixed\"><parent \
             link=\"base\"/><child link=\"cam\"/></joint></robot>",
        )
        .unwrap();
        let (r, m) = check(&path, &LoadOptions::default());
        let text = r.to_string();
        // Strictly refused, naming the link; with `balance` it takes a small sphere's inertia.
        assert_eq!(r.loads_with, Some(InertiaRepair::Balance), "{text}");
        assert!(
            text.contains("strictly, it does not load") && text.contains("`cam`"),
            "{text}"
        );
        assert!(text.contains("1 cm sphere"), "{text}");
        let m = m.unwrap();
        let cam = &m.links[m.link("cam").unwrap()];
        assert!((cam.inertia[(0, 0)] - 0.4 * 0.2 * 1e-4).abs() < 1e-12);
    }
}
