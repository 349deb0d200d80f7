//! Articulated objects: rigid parts (URDF links) connected by revolute, prismatic or fixed
//! joints. Owns the model ([`Articulated`]), its forward kinematics (each part's pose in the
//! object frame at a joint state), the anchor link's choice, and the URDF reader and writer
//! ([`urdf`]). The free part is posed by the ordinary pose stage and the joints by
//! [`crate::pose::joints`]; the per-part metrics belong to [`crate::eval`].
//!
//! Frames: the object frame is the root link's frame, the frame `scene_gt.json`'s pose and
//! `models/obj_XXXXXX.ply` use. A joint's `origin` is `parent_from_joint` at state 0; its
//! motion (rotation about `axis`, or translation along it, in the joint frame) maps the child
//! link's frame into the joint frame: `parent_from_child(q) = origin · motion(q)`.

pub mod urdf;

use crate::geometry::Pose;
use crate::mesh::Mesh;
use glam::{Mat3, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// What can go wrong building or reading an articulated model. Each variant names the joint,
/// link or value, and the file last.
#[derive(Debug, thiserror::Error)]
pub enum ArticulatedError {
    #[error("cannot read URDF {}: {reason}", path.display())]
    Io { reason: String, path: PathBuf },
    #[error("cannot write URDF {}: {reason}", path.display())]
    Write { reason: String, path: PathBuf },
    #[error("bad URDF XML: {reason}: {}", path.display())]
    Xml { reason: String, path: PathBuf },
    #[error("joint '{joint}' has type '{kind}', which partpose does not support (revolute, continuous, prismatic or fixed): {}", path.display())]
    UnknownJointType {
        joint: String,
        kind: String,
        path: PathBuf,
    },
    #[error("joint '{joint}' has its limits reversed (lower {lower} > upper {upper}): {}", path.display())]
    LimitsReversed {
        joint: String,
        lower: f64,
        upper: f64,
        path: PathBuf,
    },
    #[error("link '{link}' has no visual mesh (every part needs one to be rendered): {}", path.display())]
    NoMesh { link: String, path: PathBuf },
    #[error("link '{link}' refers to mesh {}, which does not exist: {}", mesh.display(), path.display())]
    MissingMesh {
        link: String,
        mesh: PathBuf,
        path: PathBuf,
    },
    #[error("link '{link}': cannot load its mesh: {source}")]
    Mesh {
        link: String,
        #[source]
        source: Box<crate::mesh::MeshError>,
    },
    #[error("joint '{joint}' names {role} link '{link}', which is not defined: {}", path.display())]
    UnknownLink {
        joint: String,
        role: &'static str,
        link: String,
        path: PathBuf,
    },
    #[error("joint '{joint}' has a zero axis: {}", path.display())]
    ZeroAxis { joint: String, path: PathBuf },
    #[error("the links do not form one tree ({reason}): {}", path.display())]
    NotATree { reason: String, path: PathBuf },
    #[error("joint state for '{joint}': {reason}")]
    State { joint: String, reason: String },
}

/// How a joint moves its child.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointKind {
    /// Rotation about the axis by q radians, within [lower, upper].
    Revolute,
    /// Translation along the axis by q metres, within [lower, upper].
    Prismatic,
    /// No motion; the child is rigidly attached.
    Fixed,
}

/// One joint: the child link's motion relative to its parent.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    /// Link indices.
    pub parent: usize,
    pub child: usize,
    /// `parent_from_joint` at state 0.
    pub origin: Pose,
    /// Unit axis in the joint frame.
    pub axis: Vec3,
    /// Limits (radians or metres); both 0 for a fixed joint.
    pub lower: f32,
    pub upper: f32,
}

impl Joint {
    /// `joint_from_child` at state `q`.
    pub fn motion(&self, q: f32) -> Pose {
        match self.kind {
            JointKind::Revolute => Pose::new(Mat3::from_axis_angle(self.axis, q), Vec3::ZERO),
            JointKind::Prismatic => Pose::new(Mat3::IDENTITY, self.axis * q),
            JointKind::Fixed => Pose::IDENTITY,
        }
    }

    /// `parent_from_child` at state `q`.
    pub fn parent_from_child(&self, q: f32) -> Pose {
        self.origin.compose(&self.motion(q))
    }

    pub fn is_movable(&self) -> bool {
        self.kind != JointKind::Fixed
    }

    /// The joint's unit for reports: degrees for a revolute joint, millimetres for a prismatic one.
    pub fn unit(&self) -> &'static str {
        match self.kind {
            JointKind::Revolute => "deg",
            JointKind::Prismatic => "mm",
            JointKind::Fixed => "",
        }
    }

    /// A state in the joint's report unit (degrees or millimetres).
    pub fn in_unit(&self, q: f32) -> f64 {
        match self.kind {
            JointKind::Revolute => (q as f64).to_degrees(),
            JointKind::Prismatic => q as f64 * 1000.0,
            JointKind::Fixed => 0.0,
        }
    }
}

/// One rigid part: its mesh in the link frame (metres).
#[derive(Debug, Clone)]
pub struct Link {
    pub name: String,
    pub mesh: Mesh,
}

/// Joint states by joint name (radians or metres), as `scene_gt.json` and `results.jsonl`
/// hold them. A BTreeMap so files list the joints in a stable order.
pub type JointStates = BTreeMap<String, f32>;

/// An articulated object: links and the joints of one tree rooted at `root`.
#[derive(Debug, Clone)]
pub struct Articulated {
    pub name: String,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
    /// The root link (its frame is the object frame).
    pub root: usize,
}

impl Articulated {
    /// Builds a model and checks that the joints form one tree over the links (every link but
    /// the root is the child of exactly one joint, and every link is reached from the root).
    pub fn new(
        name: String,
        links: Vec<Link>,
        joints: Vec<Joint>,
        path: &std::path::Path,
    ) -> Result<Articulated, ArticulatedError> {
        let not_a_tree = |reason: String| ArticulatedError::NotATree {
            reason,
            path: path.to_path_buf(),
        };
        if links.is_empty() {
            return Err(not_a_tree("no links".into()));
        }
        let mut parent_of = vec![None; links.len()];
        for (j, joint) in joints.iter().enumerate() {
            if parent_of[joint.child].replace(j).is_some() {
                return Err(not_a_tree(format!(
                    "link '{}' is the child of two joints",
                    links[joint.child].name
                )));
            }
        }
        let roots: Vec<usize> = (0..links.len())
            .filter(|&l| parent_of[l].is_none())
            .collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots.iter().map(|&l| links[l].name.as_str()).collect();
            return Err(not_a_tree(format!(
                "{} links have no parent joint: {}",
                roots.len(),
                names.join(", ")
            )));
        }
        let model = Articulated {
            name,
            links,
            joints,
            root: roots[0],
        };
        // Every link reached from the root (a cycle would leave some unreached).
        let order = model.joint_order();
        if order.len() != model.joints.len() {
            return Err(not_a_tree("the joints form a cycle".into()));
        }
        Ok(model)
    }

    /// Joint indices ordered from the root outwards (each joint after its parent link's joint).
    pub fn joint_order(&self) -> Vec<usize> {
        let mut order = Vec::with_capacity(self.joints.len());
        let mut frontier = vec![self.root];
        while let Some(link) = frontier.pop() {
            for (j, joint) in self.joints.iter().enumerate() {
                if joint.parent == link && !order.contains(&j) {
                    order.push(j);
                    frontier.push(joint.child);
                }
            }
        }
        order
    }

    /// The movable joints, in [`Articulated::joint_order`].
    pub fn movable_joints(&self) -> Vec<usize> {
        self.joint_order()
            .into_iter()
            .filter(|&j| self.joints[j].is_movable())
            .collect()
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// A state vector (one entry per joint, fixed joints 0) from named states; joints not named
    /// take the middle of their range.
    pub fn state_vector(&self, states: &JointStates) -> Result<Vec<f32>, ArticulatedError> {
        for name in states.keys() {
            if self.joint_index(name).is_none() {
                return Err(ArticulatedError::State {
                    joint: name.clone(),
                    reason: format!("model '{}' has no joint of that name", self.name),
                });
            }
        }
        Ok(self
            .joints
            .iter()
            .map(|j| match j.kind {
                JointKind::Fixed => 0.0,
                _ => states
                    .get(&j.name)
                    .copied()
                    .unwrap_or(0.5 * (j.lower + j.upper)),
            })
            .collect())
    }

    /// Named states of the movable joints from a state vector.
    pub fn named_states(&self, q: &[f32]) -> JointStates {
        self.joints
            .iter()
            .zip(q)
            .filter(|(j, _)| j.is_movable())
            .map(|(j, &v)| (j.name.clone(), v))
            .collect()
    }

    /// Every link's pose in the object (root) frame at state `q` (one entry per joint).
    pub fn object_from_links(&self, q: &[f32]) -> Vec<Pose> {
        let mut poses = vec![Pose::IDENTITY; self.links.len()];
        for j in self.joint_order() {
            let joint = &self.joints[j];
            let s = q.get(j).copied().unwrap_or(0.0);
            poses[joint.child] = poses[joint.parent].compose(&joint.parent_from_child(s));
        }
        poses
    }

    /// The links whose pose in the object frame depends on joint `j` (its child's subtree).
    pub fn moved_by(&self, j: usize) -> Vec<usize> {
        let mut out = vec![self.joints[j].child];
        let mut i = 0;
        while i < out.len() {
            let link = out[i];
            for joint in &self.joints {
                if joint.parent == link {
                    out.push(joint.child);
                }
            }
            i += 1;
        }
        out
    }

    /// All links merged into one mesh in the object frame at state `q`, with the link index of
    /// every triangle.
    pub fn mesh_at(&self, q: &[f32]) -> (Mesh, Vec<u32>) {
        let poses = self.object_from_links(q);
        let mut merged: Option<Mesh> = None;
        let mut labels = Vec::new();
        for (l, link) in self.links.iter().enumerate() {
            let m = link.mesh.transformed(&poses[l]);
            labels.extend(std::iter::repeat_n(l as u32, m.triangles.len()));
            match merged.as_mut() {
                Some(acc) => acc.merge(&m),
                None => merged = Some(m),
            }
        }
        (merged.unwrap_or_default(), labels)
    }

    /// The anchor (free) link: the one named `named`, else the one an ROI centre (object
    /// frame, at state `q_ref`) falls in: the link whose bounding box, placed at `q_ref`, is
    /// nearest (0 inside), ties going to the nearer box centre. The ROI's offset thus chooses
    /// the anchor part.
    pub fn anchor_link(
        &self,
        q_ref: &[f32],
        roi_centre_object: Vec3,
        named: Option<&str>,
    ) -> Result<usize, ArticulatedError> {
        if let Some(name) = named {
            return self
                .link_index(name)
                .ok_or_else(|| ArticulatedError::State {
                    joint: format!("joints.anchor = {name}"),
                    reason: format!(
                        "model '{}' has no link of that name (links: {})",
                        self.name,
                        self.links
                            .iter()
                            .map(|l| l.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                });
        }
        let poses = self.object_from_links(q_ref);
        let mut best = ((f32::INFINITY, f32::INFINITY), self.root);
        for (l, link) in self.links.iter().enumerate() {
            let b = link.mesh.bounds();
            let p = poses[l].inverse().transform_point(roi_centre_object);
            let key = (
                (p - p.clamp(b.min, b.max())).length(),
                p.distance(b.center()),
            );
            if key < best.0 {
                best = (key, l);
            }
        }
        Ok(best.1)
    }

    /// Clamps each movable joint's state into its limits.
    pub fn clamp(&self, q: &mut [f32]) {
        for (j, v) in self.joints.iter().zip(q.iter_mut()) {
            *v = match j.kind {
                JointKind::Fixed => 0.0,
                _ => v.clamp(j.lower, j.upper),
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// A tetrahedron of 10 mm edges near the origin, one colour.
    fn unit_box(colour: Vec3) -> Mesh {
        let positions = vec![
            Vec3::ZERO,
            Vec3::new(0.01, 0.0, 0.0),
            Vec3::new(0.0, 0.01, 0.0),
            Vec3::new(0.0, 0.0, 0.01),
        ];
        let mut m = Mesh {
            normals: vec![Vec3::Z; 4],
            colors: vec![colour; 4],
            uvs: vec![],
            texture: None,
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            positions,
        };
        m.compute_normals();
        m
    }

    fn two_links(kind: JointKind) -> Articulated {
        let links = vec![
            Link {
                name: "base".into(),
                mesh: unit_box(Vec3::ONE),
            },
            Link {
                name: "lid".into(),
                mesh: unit_box(Vec3::X),
            },
        ];
        let joints = vec![Joint {
            name: "hinge".into(),
            kind,
            parent: 0,
            child: 1,
            origin: Pose::new(Mat3::IDENTITY, Vec3::new(0.1, 0.0, 0.0)),
            axis: Vec3::Z,
            lower: -1.0,
            upper: 1.0,
        }];
        Articulated::new("t".into(), links, joints, Path::new("t.urdf")).unwrap()
    }

    #[test]
    fn a_revolute_joint_turns_the_child_about_its_origin() {
        let m = two_links(JointKind::Revolute);
        let poses = m.object_from_links(&[std::f32::consts::FRAC_PI_2]);
        // The child's x axis turns onto the object's y axis; its origin stays at the hinge.
        let p = poses[1].transform_point(Vec3::new(0.05, 0.0, 0.0));
        assert!((p - Vec3::new(0.1, 0.05, 0.0)).length() < 1e-6, "{p}");
    }

    #[test]
    fn a_prismatic_joint_slides_the_child_along_its_axis() {
        let m = two_links(JointKind::Prismatic);
        let poses = m.object_from_links(&[0.03]);
        assert!((poses[1].translation - Vec3::new(0.1, 0.0, 0.03)).length() < 1e-6);
        let (mesh, labels) = m.mesh_at(&[0.03]);
        assert_eq!(labels.len(), mesh.triangles.len());
        assert_eq!(labels.iter().filter(|&&l| l == 1).count(), labels.len() / 2);
    }

    #[test]
    fn a_link_with_two_parents_is_not_a_tree() {
        let m = two_links(JointKind::Revolute);
        let mut joints = m.joints.clone();
        joints.push(joints[0].clone());
        joints[1].name = "again".into();
        let err = Articulated::new("t".into(), m.links, joints, Path::new("t.urdf")).unwrap_err();
        assert!(err.to_string().contains("child of two joints"), "{err}");
    }
}
