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
            for needed in ["effort", "velocity"] {
                if n.attribute(needed).is_none() {
                    return Some(format!(
                        "{}: `{needed}` is missing (URDF requires it)",
                        at(n)
                    ));
                }
            }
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
