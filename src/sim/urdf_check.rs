//! Where a URDF the parser refuses goes wrong.
//!
//! `urdf-rs` reports what it could not read (a vector of the wrong length, a missing attribute)
//! but not where. When it refuses a document, [`locate`] reads the XML again with `roxmltree` and
//! looks for the first element that breaks one of URDF's rules that the parser enforces: the
//! XML itself (with its line and column), an unexpanded xacro expression or element, a vector
//! attribute with the wrong number of values, a number that is not one, a `<limit>` without its
//! `effort` or `velocity`, a second `<axis>` in a joint, and a `<geometry>` of none of URDF's
//! shapes. It names the element by its path of tags (with their `name`s) and its line.

/// Attributes holding a fixed number of numbers, by name.
const VECTORS: [(&str, usize); 5] = [
    ("xyz", 3),
    ("rpy", 3),
    ("size", 3),
    ("rgba", 4),
    ("scale", 3),
];

/// Attributes holding one number, by the element they are on.
const NUMBERS: [(&str, &[&str]); 9] = [
    ("mass", &["value"]),
    ("inertia", &["ixx", "ixy", "ixz", "iyy", "iyz", "izz"]),
    ("limit", &["lower", "upper", "effort", "velocity"]),
    ("cylinder", &["radius", "length"]),
    ("capsule", &["radius", "length"]),
    ("sphere", &["radius"]),
    ("mimic", &["multiplier", "offset"]),
    ("dynamics", &["damping", "friction"]),
    (
        "safety_controller",
        &[
            "soft_lower_limit",
            "soft_upper_limit",
            "k_position",
            "k_velocity",
        ],
    ),
];

/// URDF's geometries.
const SHAPES: [&str; 5] = ["box", "cylinder", "sphere", "capsule", "mesh"];

/// The element and line of the first problem found in `text`, and what it is; `None` when none of
/// the rules above is broken (the parser's own message then stands alone).
pub fn locate(text: &str) -> Option<String> {
    let doc = match roxmltree::Document::parse(text) {
        Ok(d) => d,
        Err(e) => return Some(format!("the XML: {e}")),
    };
    let at = |n: roxmltree::Node| {
        let pos = doc.text_pos_at(n.range().start);
        format!("line {}, {}", pos.row, path(n))
    };
    for n in doc.descendants().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        if n.tag_name()
            .namespace()
            .is_some_and(|ns| ns.contains("xacro"))
        {
            return Some(format!(
                "{}: a xacro element (`xacro:{tag}`): expand the file with xacro first",
                at(n)
            ));
        }
        for a in n.attributes() {
            if a.value().contains("${") || a.value().contains("$(") {
                return Some(format!(
                    "{}: {}=\"{}\" is an unexpanded xacro expression: expand the file with xacro first",
                    at(n),
                    a.name(),
                    a.value()
                ));
            }
        }
        for (name, len) in VECTORS {
            let Some(v) = n.attribute(name) else { continue };
            let parts: Vec<&str> = v.split_whitespace().collect();
            if parts.len() != len {
                return Some(format!(
                    "{}: {name}=\"{v}\" has {} values, {len} expected",
                    at(n),
                    parts.len()
                ));
            }
            if let Some(bad) = parts.iter().find(|p| p.parse::<f64>().is_err()) {
                return Some(format!(
                    "{}: {name}=\"{v}\": `{bad}` is not a number",
                    at(n)
                ));
            }
        }
        for (element, names) in NUMBERS {
            if tag != element {
                continue;
            }
            for name in names {
                if let Some(v) = n.attribute(*name) {
                    if v.trim().parse::<f64>().is_err() {
                        return Some(format!("{}: {name}=\"{v}\" is not a number", at(n)));
                    }
                }
            }
        }
        let in_joint = n.parent_element().is_some_and(|p| p.has_tag_name("joint"));
        if tag == "limit" && in_joint {
            let missing: Vec<String> = ["effort", "velocity"]
                .iter()
                .filter(|a| n.attribute(**a).is_none())
                .map(|a| format!("`{a}`"))
                .collect();
            if !missing.is_empty() {
                return Some(format!(
                    "{}: {} {} missing (URDF requires both)",
                    at(n),
                    missing.join(" and "),
                    if missing.len() == 1 { "is" } else { "are" }
                ));
            }
        }
        if tag == "mesh" && n.attribute("filename").is_none() {
            return Some(format!("{}: a <mesh> without a `filename`", at(n)));
        }
        if tag == "joint" {
            let axes = n.children().filter(|c| c.has_tag_name("axis")).count();
            if axes > 1 {
                return Some(format!(
                    "{}: {axes} <axis> elements, at most one allowed",
                    at(n)
                ));
            }
        }
        if tag == "geometry" {
            let kinds: Vec<&str> = n
                .children()
                .filter(|c| c.is_element())
                .map(|c| c.tag_name().name())
                .collect();
            if let Some(other) = kinds.iter().find(|k| !SHAPES.contains(k)) {
                return Some(format!(
                    "{}: <{other}> is not a URDF geometry (box, cylinder, sphere, capsule, mesh)",
                    at(n)
                ));
            }
            if kinds.is_empty() {
                return Some(format!("{}: no shape in it", at(n)));
            }
        }
    }
    None
}

/// `robot/link[base]/visual/origin`: the element's tags from the root, with their names.
/// What Bullet and ROS read past that the strict parser refuses, made what they make of it: a
/// `<texture>` without a `filename` is left out, an `<axis>` without `xyz` (a misspelt one,
/// say) takes URDF's default axis `1 0 0`, as ROS's parser does. The text to parse (the same
/// lines: nothing is added or taken across a line) and a note for each change, with its line.
pub fn tolerate(text: &str) -> (std::borrow::Cow<'_, str>, Vec<String>) {
    let mut notes = Vec::new();
    // An XML declaration after blank lines (pybullet's biped2d): blanked out, lines kept.
    let mut owned: Option<String> = None;
    if let Some(at) = text.find("<?xml") {
        if at > 0 && text[..at].trim().is_empty() {
            if let Some(len) = text[at..].find("?>") {
                let mut t = text.to_string();
                t.replace_range(at..at + len + 2, &" ".repeat(len + 2));
                notes.push(format!(
                    "line {}: an XML declaration after blank lines, left out (XML wants it first; \
                     Bullet reads past it)",
                    text[..at].matches('\n').count() + 1
                ));
                owned = Some(t);
            }
        }
    }
    let (edited, more) = edit(owned.as_deref().unwrap_or(text));
    notes.extend(more);
    let out = match (edited, owned) {
        (Some(t), _) | (None, Some(t)) => std::borrow::Cow::Owned(t),
        (None, None) => std::borrow::Cow::Borrowed(text),
    };
    (out, notes)
}

/// The element-level tolerances of [`tolerate`]: the text edited, if anything was, and a note
/// for each edit.
fn edit(text: &str) -> (Option<String>, Vec<String>) {
    let mut notes = Vec::new();
    let Ok(doc) = roxmltree::Document::parse(text) else {
        return (None, notes);
    };
    let mut edits: Vec<(std::ops::Range<usize>, String)> = Vec::new();
    let line = |n: roxmltree::Node| doc.text_pos_at(n.range().start).row;
    // Vector attributes Bullet reads leniently: comma-separated, or more than three values.
    const VECTORS: [(&str, &str); 5] = [
        ("origin", "xyz"),
        ("origin", "rpy"),
        ("axis", "xyz"),
        ("mesh", "scale"),
        ("box", "size"),
    ];
    const SHAPES: [&str; 5] = ["box", "cylinder", "sphere", "capsule", "mesh"];
    // Number attributes Bullet reads with atof: the number a value starts with (`-1.57.`).
    const NUMBERS: [(&str, &[&str]); 7] = [
        ("limit", &["lower", "upper", "effort", "velocity"]),
        ("mass", &["value"]),
        ("inertia", &["ixx", "ixy", "ixz", "iyy", "iyz", "izz"]),
        ("mimic", &["multiplier", "offset"]),
        ("dynamics", &["damping", "friction"]),
        ("sphere", &["radius"]),
        ("cylinder", &["radius", "length"]),
    ];
    for n in doc.descendants().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        let numeric = NUMBERS
            .iter()
            .find(|(t, _)| *t == tag)
            .map_or(&[][..], |(_, names)| *names);
        for a in n.attributes().filter(|a| a.value().contains("$(optenv ")) {
            // xacro's `$(optenv NAME DEFAULT…)`, left in an expanded file (pybullet's husky):
            // the variable's value, or the default, as xacro would give it.
            if let Some(value) = optenv(a.value()) {
                notes.push(format!(
                    "line {}, {}: {}=\"{}\" read as \"{value}\" (xacro's optenv, evaluated)",
                    line(n),
                    path(n),
                    a.name(),
                    crate::text::excerpt(a.value())
                ));
                edits.push((a.range_value(), value));
            }
        }
        for a in n.attributes().filter(|a| numeric.contains(&a.name())) {
            let v = a.value().trim();
            if v.parse::<f64>().is_ok() {
                continue;
            }
            if let Some(number) = leading_number(v) {
                edits.push((a.range_value(), number.to_string()));
                notes.push(format!(
                    "line {}, {}: {}=\"{}\" read as {number} (the number it starts with, as \
                     Bullet reads it)",
                    line(n),
                    path(n),
                    a.name(),
                    crate::text::excerpt(v)
                ));
            }
        }
        for a in n.attributes() {
            if !VECTORS.contains(&(tag, a.name())) {
                continue;
            }
            let v = a.value();
            let parts: Vec<&str> = v
                .split(|c: char| c.is_whitespace() || c == ',')
                .filter(|p| !p.is_empty())
                .collect();
            let numbers = parts.len() >= 3 && parts[..3].iter().all(|p| p.parse::<f64>().is_ok());
            if numbers && (v.contains(',') || parts.len() > 3) {
                let taken = parts[..3].join(" ");
                edits.push((a.range_value(), taken.clone()));
                notes.push(format!(
                    "line {}, {}: {}=\"{}\" read as \"{taken}\" (as Bullet reads it: {})",
                    line(n),
                    path(n),
                    a.name(),
                    crate::text::excerpt(v),
                    if parts.len() > 3 {
                        "the first three values"
                    } else {
                        "commas as separators"
                    }
                ));
            }
        }
        let in_geometry = n
            .parent_element()
            .is_some_and(|p| p.has_tag_name("geometry"));
        if in_geometry && tag == "plane" {
            // pybullet's infinite plane: no URDF shape is one; the visual or collision goes.
            if let Some(shape) = n.parent_element().and_then(|g| g.parent_element()) {
                edits.push((shape.range(), String::new()));
                notes.push(format!(
                    "line {}, {}: a <plane> (pybullet's own geometry, not URDF's): this <{}> left \
                     out",
                    line(n),
                    path(n),
                    shape.tag_name().name()
                ));
            }
        } else if in_geometry && !SHAPES.contains(&tag) {
            edits.push((n.range(), String::new()));
            notes.push(format!(
                "line {}, {}: <{tag}> inside a <geometry>, left out (a geometry holds one shape; \
                 Bullet reads past it)",
                line(n),
                path(n)
            ));
        }
        if tag == "limit" && n.parent_element().is_some_and(|p| p.has_tag_name("joint")) {
            let missing: Vec<&str> = ["effort", "velocity"]
                .into_iter()
                .filter(|a| n.attribute(*a).is_none())
                .collect();
            if !missing.is_empty() {
                let at = n.range().start + "<limit".len();
                let with: String = missing.iter().map(|a| format!(" {a}=\"0\"")).collect();
                edits.push((at..at, with));
                notes.push(format!(
                    "line {}, {}: a <limit> without {}: taken as 0, as Bullet does (a servo held \
                     to 0 cannot move the joint: give the actuator's)",
                    line(n),
                    path(n),
                    missing
                        .iter()
                        .map(|a| format!("`{a}`"))
                        .collect::<Vec<_>>()
                        .join(" or ")
                ));
            }
        }
        let second_axis = tag == "axis"
            && n.parent_element().is_some_and(|p| {
                p.has_tag_name("joint")
                    && p.children()
                        .filter(|c| c.has_tag_name("axis"))
                        .position(|c| c == n)
                        .is_some_and(|k| k > 0)
            });
        if second_axis {
            edits.push((n.range(), String::new()));
            notes.push(format!(
                "line {}, {}: a second <axis>, left out (the first is the joint's, as Bullet \
                 reads it)",
                line(n),
                path(n)
            ));
        }
        if tag == "texture" && n.attribute("filename").is_none() {
            edits.push((n.range(), String::new()));
            notes.push(format!(
                "line {}, {}: a <texture> without a filename, left out (as Bullet and ROS do)",
                line(n),
                path(n)
            ));
        }
        let in_joint = n.parent_element().is_some_and(|p| p.has_tag_name("joint"));
        if tag == "axis" && in_joint && n.attribute("xyz").is_none() {
            let others: Vec<String> = n.attributes().map(|a| format!("`{}`", a.name())).collect();
            // Just after the tag's name.
            let at = n.range().start + "<axis".len();
            edits.push((at..at, " xyz=\"1 0 0\"".into()));
            notes.push(format!(
                "line {}, {}: an <axis> without `xyz`{}: URDF's default axis 1 0 0 taken (as ROS \
                 does); give it xyz=\"x y z\"",
                line(n),
                path(n),
                match others.is_empty() {
                    true => String::new(),
                    false => format!(" (it has {}: misspelt?)", others.join(", ")),
                }
            ));
        }
    }
    if edits.is_empty() {
        return (None, notes);
    }
    // An edit inside a part left out goes with it.
    let removed: Vec<std::ops::Range<usize>> = edits
        .iter()
        .filter(|(r, with)| with.is_empty() && !r.is_empty())
        .map(|(r, _)| r.clone())
        .collect();
    edits.retain(|(r, _)| {
        !removed
            .iter()
            .any(|o| o != r && o.start <= r.start && r.end <= o.end)
    });
    edits.sort_by_key(|(r, _)| std::cmp::Reverse(r.start));
    let mut out = text.to_string();
    for (r, with) in edits {
        out.replace_range(r, &with);
    }
    (Some(out), notes)
}

/// `v` with each `$(optenv NAME DEFAULT…)` replaced by the variable's value or its default (None
/// where one is not closed).
fn optenv(v: &str) -> Option<String> {
    let mut out = String::new();
    let mut rest = v;
    while let Some(at) = rest.find("$(optenv ") {
        out.push_str(&rest[..at]);
        let inner = &rest[at + "$(optenv ".len()..];
        let end = inner.find(')')?;
        let mut words = inner[..end].split_whitespace();
        let name = words.next()?;
        let default: Vec<&str> = words.collect();
        out.push_str(&std::env::var(name).unwrap_or_else(|_| default.join(" ")));
        rest = &inner[end + 1..];
    }
    out.push_str(rest);
    Some(out)
}

/// The number `v` starts with, where what follows it is punctuation only (`-1.57.` gives
/// `-1.57`; `1.5abc` and `$(arg x)` give none).
fn leading_number(v: &str) -> Option<&str> {
    let end = v
        .char_indices()
        .find(|(_, c)| !(c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E')))
        .map_or(v.len(), |(i, _)| i);
    let rest_ok = v[end..]
        .chars()
        .all(|c| c.is_ascii_punctuation() || c.is_whitespace());
    if !rest_ok {
        return None;
    }
    (1..=end)
        .rev()
        .map(|k| &v[..k])
        .find(|p| p.parse::<f64>().is_ok())
        .filter(|p| v[p.len()..].chars().all(|c| !c.is_ascii_alphanumeric()))
}

fn path(n: roxmltree::Node) -> String {
    let mut parts: Vec<String> = n
        .ancestors()
        .filter(|a| a.is_element())
        .map(|a| match a.attribute("name") {
            Some(name) => format!("<{} name=\"{name}\">", a.tag_name().name()),
            None => format!("<{}>", a.tag_name().name()),
        })
        .collect();
    parts.reverse();
    parts.join("/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_texture_without_a_file_and_an_axis_without_xyz_are_taken_as_ros_takes_them() {
        let text = "<robot name=\"r\">\n<link name=\"a\"><visual><geometry><box size=\"1 1 1\"/>\
                    </geometry><material name=\"m\"><texture/></material></visual></link>\n\
                    <link name=\"b\"/>\n<joint name=\"j\" type=\"revolute\"><parent link=\"a\"/>\
                    <child link=\"b\"/>\n<axis xzy=\"0 0 1\"/><limit lower=\"-1\" upper=\"1\" \
                    effort=\"1\" velocity=\"1\"/></joint>\n</robot>";
        let (fixed, notes) = tolerate(text);
        assert_eq!(notes.len(), 2, "{notes:?}");
        assert!(
            notes[0].starts_with("line 2,") && notes[0].contains("<texture>"),
            "{notes:?}"
        );
        assert!(
            notes[1].starts_with("line 5,") && notes[1].contains("`xzy`"),
            "{notes:?}"
        );
        assert_eq!(fixed.lines().count(), text.lines().count());
        assert!(!fixed.contains("<texture") && fixed.contains("<axis xyz=\"1 0 0\" xzy"));
        let m = crate::sim::Model::parse_str(text).unwrap();
        assert_eq!(m.joints[0].axis.into_inner(), nalgebra::Vector3::x());
        assert!(
            m.notes.iter().any(|n| n.contains("misspelt")),
            "{:?}",
            m.notes
        );
        // Nothing to tolerate: the text itself.
        let plain = "<robot name=\"r\"><link name=\"a\"/></robot>";
        assert!(matches!(tolerate(plain).0, std::borrow::Cow::Borrowed(_)));
    }

    #[test]
    fn what_bullet_reads_past_is_read_as_it_reads_it_each_with_its_line() {
        let text = "\n\n<?xml version=\"1.0\"?>\n<robot name=\"r\">\n\
                    <link name=\"a\"><visual><origin xyz=\"0.1, 0, 0.2\" rpy=\"0 0 1 0\"/>\
                    <geometry><box size=\"1 1 1\"/><material name=\"m\"/></geometry></visual>\n\
                    <collision><geometry><plane normal=\"0 0 1\"/></geometry></collision></link>\n\
                    <link name=\"b\"/>\n<joint name=\"j\" type=\"revolute\"><parent link=\"a\"/>\
                    <child link=\"b\"/><axis xyz=\"0 0 1\"/>\n<axis xyz=\"1 0 0\"/><limit \
                    lower=\"-1.57.\" upper=\"1\" effort=\"1\" velocity=\"1\"/>\
                    <origin rpy=\"$(optenv TELETWIN_NO_SUCH_VAR 0 0 0.5)\"/></joint>\n</robot>";
        let (fixed, notes) = tolerate(text);
        let all = notes.join("\n");
        for (says, at) in [
            ("XML declaration after blank lines", "line 3"),
            ("xyz=\"0.1, 0, 0.2\" read as \"0.1 0 0.2\"", "line 5"),
            ("rpy=\"0 0 1 0\" read as \"0 0 1\"", "line 5"),
            ("<material> inside a <geometry>", "line 5"),
            ("a <plane>", "line 6"),
            ("a second <axis>", "line 9"),
            ("lower=\"-1.57.\" read as -1.57", "line 9"),
            ("read as \"0 0 0.5\" (xacro's optenv", "line 9"),
        ] {
            assert!(
                notes.iter().any(|n| n.contains(says) && n.starts_with(at)),
                "{says} at {at}:\n{all}"
            );
        }
        assert_eq!(fixed.lines().count(), text.lines().count());
        let m = crate::sim::Model::parse_str(&fixed).unwrap();
        let j = &m.joints[0];
        assert_eq!(j.limits.0, -1.57);
        assert_eq!(j.axis.into_inner(), nalgebra::Vector3::z());
        assert!(m.links[0].collisions.is_empty());
        assert_eq!(m.links[0].visuals.len(), 1);
        // A number with letters after it is not a number Bullet would read either.
        assert_eq!(leading_number("1.5abc"), None);
        assert_eq!(leading_number("$(arg x)"), None);
        assert_eq!(leading_number("2."), Some("2."));
    }

    #[test]
    fn a_limit_without_effort_and_velocity_names_both() {
        let text = "<robot name=\"r\"><link name=\"a\"/><link name=\"b\"/><joint name=\"j\" \
                    type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/><limit \
                    lower=\"-1\" upper=\"1\"/></joint></robot>";
        let found = locate(text).unwrap();
        assert!(
            found.contains("`effort` and `velocity` are missing"),
            "{found}"
        );
    }

    fn robot(body: &str) -> String {
        format!("<robot name=\"r\">\n<link name=\"a\">\n{body}\n</link>\n</robot>")
    }

    #[test]
    fn each_rule_names_the_element_and_its_line() {
        let e = locate(&robot(
            "<visual><origin xyz=\"1 2\"/><geometry><box size=\"1 1 1\"/></geometry></visual>",
        ))
        .unwrap();
        assert_eq!(
            e,
            "line 3, <robot name=\"r\">/<link name=\"a\">/<visual>/<origin>: xyz=\"1 2\" has 2 values, 3 expected"
        );
        let e = locate(&robot("<inertial><mass value=\"heavy\"/></inertial>")).unwrap();
        assert!(e.contains("<mass>") && e.contains("not a number"), "{e}");
        let e = locate(&robot(
            "<visual><geometry><plane normal=\"0 0 1\"/></geometry></visual>",
        ))
        .unwrap();
        assert!(e.contains("<plane> is not a URDF geometry"), "{e}");
        let e = locate(&robot("<visual><origin xyz=\"${x} 0 0\"/></visual>")).unwrap();
        assert!(e.contains("unexpanded xacro"), "{e}");
        let joint = "<robot name=\"r\"><link name=\"a\"/><link name=\"b\"/>\n<joint name=\"j\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/>\n<limit lower=\"0\" upper=\"1\" effort=\"1\"/></joint></robot>";
        let e = locate(joint).unwrap();
        assert!(
            e.starts_with("line 3, ")
                && e.contains("<joint name=\"j\">/<limit>")
                && e.contains("`velocity`"),
            "{e}"
        );
        let e = locate("<robot name=\"r\"><link name=\"a\"></robot>").unwrap();
        assert!(e.starts_with("the XML: "), "{e}");
        assert_eq!(
            locate(&robot(
                "<visual><geometry><sphere radius=\"1\"/></geometry></visual>"
            )),
            None
        );
    }
}
