//! Rerun recordings (`.rrd`) of estimates and tracks, for the Rerun viewer.
//!
//! Built with the `rerun` cargo feature: Rerun's own Rust logging SDK (`re_sdk` 0.36.3, the SDK
//! the `rerun` crate re-exports). Without it,
//! [`Recorder::create`] fails with an error that says how to build it, and nothing else
//! changes.
//!
//! What a recording holds, per scene `S` (`scene_000048`) and object `O` (`obj_000001`); every
//! entity is on the timelines `image` (the image's place in the run) and `im_id`:
//!
//! | entity | what |
//! |---|---|
//! | `S/camera` | `Transform3D` world from camera (BOP's `cam_R_w2c`, inverted; identity when the dataset has none), `Pinhole` (`cam_K`, resolution) |
//! | `S/camera/rgb`, `S/camera/depth` | the image as stored (`EncodedImage`), the depth in metres (`DepthImage`) |
//! | `S/camera/O/observed` | the captured points inside the estimate's ROI sphere (camera frame, coloured) |
//! | `S/camera/O/estimate` | `Transform3D` camera from object; children `mesh` (`Mesh3D`, model frame), `roi` (`Ellipsoids3D`, the ROI sphere), `grasp` (`Transform3D` + `Arrows3D`: approach and closing axes) |
//! | `S/camera/O/truth` | `Transform3D` from `scene_gt.json`, child `mesh` |
//! | `S/camera/O/hypotheses` | the best refined hypotheses as oriented boxes labelled with rank and score |
//! | `S/camera/O/result` | `TextDocument`: status, score, errors, or why the pair failed |
//!
//! A pair without an estimate (failed) clears `estimate`, `observed` and `hypotheses` on its
//! image, so the viewer never shows an earlier image's pose as this one's.

use crate::dataset::{Dataset, ImageId};
use crate::geometry::Pose;
use crate::roi::RoiParams;
use std::path::Path;

/// One (image, object) to record. Poses are camera from object, metres.
#[derive(Debug, Clone, Default)]
pub struct PairRecord<'a> {
    /// The image's place in the run (the `image` timeline).
    pub sequence: i64,
    pub obj_id: u32,
    pub estimate: Option<Pose>,
    pub score: Option<f32>,
    /// Why there is no estimate.
    pub reason: Option<&'a str>,
    pub truth: Option<Pose>,
    pub roi: Option<RoiParams>,
    /// Refined hypotheses and their scores, best first (the first few are recorded).
    pub hypotheses: &'a [(Pose, f32)],
    pub t_err_mm: Option<f32>,
    pub r_err_rad: Option<f32>,
    /// Free text for the result document (e.g. `track` or `estimate` for a tracking run).
    pub note: Option<&'a str>,
}

/// How many refined hypotheses a pair records.
pub const RECORDED_HYPOTHESES: usize = 5;

/// The most triangles a recorded mesh keeps: the viewer needs the shape, not the scan's detail,
/// and each pair logs its meshes again (so that they follow the image they belong to).
pub const RECORDED_MESH_TRIANGLES: usize = 20_000;

pub use imp::Recorder;

/// What a recording holds, as `read` decodes it from an `.rrd` file (with the `rerun` feature).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Contents {
    /// Entity path → the components logged on it (e.g. `Transform3D:translation`), and how
    /// many rows carry data.
    pub entities: std::collections::BTreeMap<String, (std::collections::BTreeSet<String>, usize)>,
    /// Every `Transform3D` translation logged, by entity path, in file order.
    pub translations: std::collections::BTreeMap<String, Vec<[f32; 3]>>,
    /// Timelines seen.
    pub timelines: std::collections::BTreeSet<String>,
}

#[cfg(feature = "rerun")]
pub use imp::read;

#[cfg(not(feature = "rerun"))]
mod imp {
    use super::*;

    /// Without the `rerun` feature: every recording is refused with how to get one.
    pub struct Recorder {}

    impl Recorder {
        pub fn create(path: &Path, _app: &'static str) -> anyhow::Result<Recorder> {
            anyhow::bail!(
                "{}: this partpose was built without Rerun recordings; build it with \
                 `cargo build --release --features rerun`",
                path.display()
            )
        }

        pub fn log_pair(
            &mut self,
            _ds: &Dataset,
            _id: ImageId,
            _pair: &PairRecord<'_>,
        ) -> anyhow::Result<()> {
            Ok(())
        }

        pub fn finish(self) -> anyhow::Result<()> {
            Ok(())
        }
    }
}

#[cfg(feature = "rerun")]
mod imp {
    use super::*;
    /// The SDK's names as the `rerun` crate spells them.
    mod rerun {
        pub use re_log_encoding;
        pub use re_sdk::log;
        pub use re_sdk::{RecordingStream, RecordingStreamBuilder};
        pub use re_sdk_types::archetypes::*;
        pub use re_sdk_types::components;
        pub use re_sdk_types::components::{Color, Radius};
        pub use re_sdk_types::datatypes::{ChannelDatatype, Quaternion};
    }
    use crate::grasp::{grasp_for_estimate, plan_grasp, rigid_box, GraspConfig, ObjectGrasp};
    use crate::mesh::{Bounds, Mesh};
    use anyhow::Context;
    use glam::{Mat3, Quat, Vec3};
    use std::collections::BTreeMap;

    fn quat(m: Mat3) -> rerun::Quaternion {
        let q = Quat::from_mat3(&m).normalize();
        rerun::Quaternion::from_xyzw([q.x, q.y, q.z, q.w])
    }

    fn transform(p: &Pose) -> rerun::Transform3D {
        rerun::Transform3D::from_translation_rotation(p.translation.to_array(), quat(p.rotation))
    }

    /// What an object needs once: its recorded mesh, box and grasp plan per ROI.
    struct Object {
        mesh: rerun::Mesh3D,
        positions: Vec<Vec3>,
        bounds: Bounds,
        grasps: BTreeMap<[u32; 4], Option<ObjectGrasp>>,
    }

    /// The image being recorded, read once for all its objects.
    struct Shown {
        id: ImageId,
        rgb: image::RgbImage,
        depth: crate::dataset::DepthImage,
        k: crate::geometry::Intrinsics,
        world_from_camera: Pose,
    }

    /// An open recording. Pairs are logged as they come; the file is complete after
    /// [`Recorder::finish`].
    pub struct Recorder {
        rec: rerun::RecordingStream,
        objects: BTreeMap<u32, Object>,
        /// The image whose camera and pixels were logged last.
        shown: Option<Shown>,
    }

    impl Recorder {
        /// Starts a recording into `path` (created or replaced) for application `app`.
        pub fn create(path: &Path, app: &'static str) -> anyhow::Result<Recorder> {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            let rec = rerun::RecordingStreamBuilder::new(app)
                .save(path)
                .with_context(|| format!("creating the Rerun recording {}", path.display()))?;
            Ok(Recorder {
                rec,
                objects: BTreeMap::new(),
                shown: None,
            })
        }

        fn object(&mut self, ds: &Dataset, obj_id: u32) -> anyhow::Result<&mut Object> {
            match self.objects.entry(obj_id) {
                std::collections::btree_map::Entry::Occupied(slot) => Ok(slot.into_mut()),
                std::collections::btree_map::Entry::Vacant(slot) => {
                    let full = ds.load_mesh(obj_id)?;
                    let bounds = ds.model(obj_id)?.bounds;
                    let mut shown = if full.triangles.len() > RECORDED_MESH_TRIANGLES {
                        full.simplified(RECORDED_MESH_TRIANGLES)
                    } else {
                        full.clone()
                    };
                    if shown.texture.is_some() {
                        shown.bake_texture_into_colors();
                    }
                    Ok(slot.insert(Object {
                        mesh: mesh3d(&shown),
                        positions: full.positions,
                        bounds,
                        grasps: BTreeMap::new(),
                    }))
                }
            }
        }

        /// Logs the image's camera and pixels unless they are the last image's, and keeps
        /// them for its objects.
        fn log_image(&mut self, ds: &Dataset, id: ImageId) -> anyhow::Result<()> {
            if self.shown.as_ref().is_some_and(|s| s.id == id) {
                return Ok(());
            }
            let scene = image_of(id);
            let k = ds.intrinsics(id)?;
            let world_from_camera = ds.camera(id)?.world_from_camera.unwrap_or_default();
            let camera = format!("{scene}/camera");
            self.rec
                .log(camera.as_str(), &transform(&world_from_camera))?;
            // Rerun's pixel (0, 0) spans [0, 1]²; BOP's cam_K puts pixel centres at integers.
            self.rec.log(
                camera.as_str(),
                &rerun::Pinhole::from_focal_length_and_resolution(
                    [k.fx, k.fy],
                    [k.width as f32, k.height as f32],
                )
                .with_principal_point([k.cx + 0.5, k.cy + 0.5]),
            )?;
            let rgb_path = ds.rgb_path(id);
            let bytes = std::fs::read(&rgb_path)
                .with_context(|| format!("reading {}", rgb_path.display()))?;
            self.rec.log(
                format!("{camera}/rgb"),
                &rerun::EncodedImage::from_file_contents(bytes),
            )?;
            let depth = ds.load_depth(id)?;
            let raw: Vec<u8> = depth.depth_m.iter().flat_map(|d| d.to_le_bytes()).collect();
            self.rec.log(
                format!("{camera}/depth"),
                &rerun::DepthImage::from_data_type_and_bytes(
                    raw,
                    [depth.width, depth.height],
                    rerun::ChannelDatatype::F32,
                )
                .with_meter(1.0),
            )?;
            self.shown = Some(Shown {
                id,
                rgb: ds.load_rgb(id)?,
                depth,
                k,
                world_from_camera,
            });
            Ok(())
        }

        /// Logs one (image, object): the image and camera the first time the image comes,
        /// then the object's estimate, truth, ROI, hypotheses, grasp and observed points.
        pub fn log_pair(
            &mut self,
            ds: &Dataset,
            id: ImageId,
            pair: &PairRecord<'_>,
        ) -> anyhow::Result<()> {
            self.rec.set_time_sequence("image", pair.sequence);
            self.rec.set_time_sequence("im_id", id.im_id as i64);
            self.log_image(ds, id)?;
            let base = object_of(id, pair.obj_id);
            self.rec.log(
                format!("{base}/result"),
                &rerun::TextDocument::new(result_text(id, pair)),
            )?;
            let obj = match self.object(ds, pair.obj_id) {
                Ok(obj) => obj,
                // No mesh (the pair failed for it): the result text says so; nothing to draw.
                Err(_) => return self.clear(&base),
            };
            let (mesh, bounds) = (obj.mesh.clone(), obj.bounds);
            if let Some(truth) = &pair.truth {
                self.rec.log(format!("{base}/truth"), &transform(truth))?;
                self.rec.log(format!("{base}/truth/mesh"), &mesh)?;
            }
            let Some(est) = pair.estimate else {
                return self.clear(&base);
            };
            self.rec.log(format!("{base}/estimate"), &transform(&est))?;
            self.rec.log(format!("{base}/estimate/mesh"), &mesh)?;
            if let Some(roi) = pair.roi {
                let centre = roi.centre(&bounds);
                let radius = 0.5 * roi.diameter(&bounds);
                self.rec.log(
                    format!("{base}/estimate/roi"),
                    &rerun::Ellipsoids3D::from_centers_and_radii([centre.to_array()], [radius])
                        .with_colors([rerun::Color::from_unmultiplied_rgba(255, 200, 0, 90)]),
                )?;
                self.log_grasp(ds, &base, pair.obj_id, &roi, &est)?;
                self.log_observed(&base, est.transform_point(centre), radius)?;
            }
            let top: Vec<&(Pose, f32)> = pair.hypotheses.iter().take(RECORDED_HYPOTHESES).collect();
            let half = (0.5 * bounds.size).to_array();
            self.rec.log(
                format!("{base}/hypotheses"),
                &rerun::Boxes3D::from_centers_and_half_sizes(
                    top.iter()
                        .map(|(p, _)| p.transform_point(bounds.center()).to_array()),
                    top.iter().map(|_| half),
                )
                .with_quaternions(top.iter().map(|(p, _)| quat(p.rotation)))
                .with_labels(
                    top.iter()
                        .enumerate()
                        .map(|(i, (_, s))| format!("#{} {s:.3}", i + 1)),
                ),
            )?;
            Ok(())
        }

        /// Nothing estimated on this image: its estimate, points and hypotheses are cleared.
        fn clear(&mut self, base: &str) -> anyhow::Result<()> {
            for child in ["estimate", "observed", "hypotheses"] {
                self.rec
                    .log(format!("{base}/{child}"), &rerun::Clear::recursive())?;
            }
            Ok(())
        }

        fn log_grasp(
            &mut self,
            ds: &Dataset,
            base: &str,
            obj_id: u32,
            roi: &RoiParams,
            est: &Pose,
        ) -> anyhow::Result<()> {
            let world_from_camera = self
                .shown
                .as_ref()
                .context("no image logged")?
                .world_from_camera;
            let obj = self.object(ds, obj_id)?;
            let key = roi.key();
            let bounds = obj.bounds;
            let positions = &obj.positions;
            let plan = obj
                .grasps
                .entry(key)
                .or_insert_with(|| {
                    rigid_box(positions, roi.centre(&bounds), roi.diameter(&bounds))
                        .map(|rigid| plan_grasp(obj_id, &rigid, &GraspConfig::default()))
                })
                .clone();
            let Some(plan) = plan else {
                return Ok(());
            };
            let g = grasp_for_estimate(&plan, est, &world_from_camera);
            let path = format!("{base}/estimate/grasp");
            self.rec
                .log(path.as_str(), &transform(&g.object_from_gripper))?;
            let reach = plan.opening_m.max(0.02);
            self.rec.log(
                path.as_str(),
                &rerun::Arrows3D::from_vectors([
                    [0.0, 0.0, -reach],
                    [0.5 * plan.opening_m, 0.0, 0.0],
                    [-0.5 * plan.opening_m, 0.0, 0.0],
                ])
                .with_origins([[0.0, 0.0, reach], [0.0; 3], [0.0; 3]])
                .with_colors([
                    rerun::Color::from_rgb(0, 200, 255),
                    rerun::Color::from_rgb(255, 60, 60),
                    rerun::Color::from_rgb(255, 60, 60),
                ])
                .with_labels([
                    if plan.fits {
                        "approach"
                    } else {
                        "approach (does not fit)"
                    },
                    "fingers",
                    "fingers",
                ]),
            )?;
            Ok(())
        }

        /// The capture's points inside the ROI sphere at the estimate (camera frame).
        fn log_observed(&mut self, base: &str, centre: Vec3, radius: f32) -> anyhow::Result<()> {
            let Shown { rgb, depth, k, .. } = self.shown.as_ref().context("no image logged")?;
            let (mut points, mut colors) = (Vec::new(), Vec::new());
            for y in 0..depth.height {
                for x in 0..depth.width {
                    let z = depth.depth_m[(y * depth.width + x) as usize];
                    if !z.is_finite() || z <= 0.0 {
                        continue;
                    }
                    let p = k.unproject(glam::Vec2::new(x as f32, y as f32), z);
                    if p.distance(centre) <= radius {
                        points.push(p.to_array());
                        let c = rgb.get_pixel(x, y).0;
                        colors.push(rerun::Color::from_rgb(c[0], c[1], c[2]));
                    }
                }
            }
            self.rec.log(
                format!("{base}/observed"),
                &rerun::Points3D::new(points)
                    .with_colors(colors)
                    .with_radii([rerun::Radius::new_ui_points(1.5)]),
            )?;
            Ok(())
        }

        /// Flushes and closes the file.
        pub fn finish(self) -> anyhow::Result<()> {
            self.rec
                .flush_blocking()
                .context("writing the Rerun recording")?;
            Ok(())
        }
    }

    fn image_of(id: ImageId) -> String {
        format!("scene_{:06}", id.scene_id)
    }

    fn object_of(id: ImageId, obj_id: u32) -> String {
        format!("{}/camera/obj_{obj_id:06}", image_of(id))
    }

    fn mesh3d(m: &Mesh) -> rerun::Mesh3D {
        let mut out = rerun::Mesh3D::new(m.positions.iter().map(|p| p.to_array()))
            .with_triangle_indices(m.triangles.iter().copied())
            .with_vertex_normals(m.normals.iter().map(|n| n.to_array()));
        if m.colors.len() == m.positions.len() {
            out = out.with_vertex_colors(m.colors.iter().map(|c| {
                let c = (c.clamp(Vec3::ZERO, Vec3::ONE) * 255.0).round();
                rerun::Color::from_rgb(c.x as u8, c.y as u8, c.z as u8)
            }));
        }
        out
    }

    /// Decodes a recording: its entities, components, timelines and translations.
    pub fn read(path: &Path) -> anyhow::Result<Contents> {
        use rerun::log::{Chunk, LogMsg};
        use rerun::re_log_encoding::DecoderApp;
        let file =
            std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
        let mut out = Contents::default();
        for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
            let msg = msg.with_context(|| format!("decoding {}", path.display()))?;
            let LogMsg::ArrowMsg(_, arrow) = msg else {
                continue;
            };
            let chunk = Chunk::from_arrow_msg(&arrow)
                .with_context(|| format!("decoding a chunk of {}", path.display()))?;
            let entity = chunk.entity_path().to_string();
            let entity = entity.trim_start_matches('/').to_string();
            for timeline in chunk.timelines().keys() {
                out.timelines.insert(timeline.to_string());
            }
            let slot = out.entities.entry(entity.clone()).or_default();
            slot.1 += chunk.num_rows();
            for d in chunk.component_descriptors() {
                slot.0.insert(d.component.to_string());
            }
            let translation = rerun::Transform3D::descriptor_translation().component;
            for batch in chunk.iter_component::<rerun::components::Translation3D>(translation) {
                for t in batch.iter() {
                    out.translations
                        .entry(entity.clone())
                        .or_default()
                        .push([t.x(), t.y(), t.z()]);
                }
            }
        }
        Ok(out)
    }

    fn result_text(id: ImageId, pair: &PairRecord<'_>) -> String {
        let mut text = format!(
            "scene {} image {} object {}\n",
            id.scene_id, id.im_id, pair.obj_id
        );
        match (pair.estimate, pair.reason) {
            (Some(_), _) => {
                text += &format!("status: ok, score {:.4}\n", pair.score.unwrap_or(f32::NAN));
                if let (Some(t), Some(r)) = (pair.t_err_mm, pair.r_err_rad) {
                    text += &format!("error vs scene_gt: {t:.1} mm, {r:.3} rad\n");
                }
            }
            (None, reason) => {
                text += &format!("status: failed: {}\n", reason.unwrap_or("no estimate"));
            }
        }
        if let Some(note) = pair.note {
            text += note;
            text.push('\n');
        }
        text
    }
}
