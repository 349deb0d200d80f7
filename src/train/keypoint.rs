//! Where the reference keypoint lies on the model, found by transferring it into renders of
//! the mesh (no pose, no labels).

use super::TrainError;
use crate::dataset::DepthImage;
use crate::features::FeatureExtractor;
use crate::geometry::{Intrinsics, Pose};
use crate::perception::Reference;
use crate::pose::{self};
use crate::render::Renderer;
use crate::roi::RoiParams;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Where the reference keypoint lies on the model, found without any pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeypointOnModel {
    /// Model frame, metres.
    pub point: Vec3,
    /// As ROI parameters (`mx`, `my`, `mz`) of the model's box.
    pub in_box: [f64; 3],
    /// The matched render's viewing ray at the point (into the model), scaled to half the box
    /// diagonal and expressed in box units (0 on a flat axis): a ROI of diameter `md` centred
    /// up to `md · inward_box` further in still holds the keypoint's surface point.
    pub inward_box: [f64; 3],
    /// Cosine similarity of the best match.
    pub similarity: f32,
    /// Which of the [`crate::pose::VIEWPOINTS`] renders it came from.
    pub view: usize,
}

/// Transfers the reference keypoint, by the same feature similarity as at test time, into
/// colour renders of the mesh from the 42 icosphere viewpoints (the object's bounding box
/// filling about 70 % of a 320×240 image), and reads the best match back through that render's
/// depth into the model frame. None when no render matched a covered pixel.
pub fn keypoint_on_model(
    renderer: &mut Renderer,
    mesh: &crate::mesh::Mesh,
    reference: &Reference,
    features: &mut dyn FeatureExtractor,
) -> Result<Option<KeypointOnModel>, TrainError> {
    const W: u32 = 320;
    const H: u32 = 240;
    let f = 0.9 * W as f32;
    let k = Intrinsics::new(f, f, (W as f32 - 1.0) / 2.0, (H as f32 - 1.0) / 2.0, W, H);
    let bounds = mesh.bounds();
    let centre = bounds.min + 0.5 * bounds.size;
    let distance = f * bounds.diagonal() / (0.7 * H as f32);
    let views: Vec<crate::render::View> = crate::pose::viewpoint_rotations()
        .into_iter()
        .step_by(crate::pose::IN_PLANE_ROTATIONS)
        .map(|r| crate::render::View {
            camera_from_object: Pose::new(r, Vec3::new(0.0, 0.0, distance) - r * centre),
            intrinsics: k,
        })
        .collect();
    let gpu = renderer.upload(mesh).map_err(pose::PoseError::from)?;
    let mut best: Option<KeypointOnModel> = None;
    // A few views per submission keep the atlas small.
    for (chunk_index, chunk) in views.chunks(8).enumerate() {
        let renders = renderer
            .render(&gpu, chunk, crate::render::RenderOptions::default())
            .map_err(pose::PoseError::from)?;
        for (i, view) in chunk.iter().enumerate() {
            let depth = DepthImage {
                width: W,
                height: H,
                depth_m: renders.depth_m(i).to_vec(),
            };
            let mask: Vec<bool> = depth.depth_m.iter().map(|z| *z > 0.0).collect();
            if !mask.iter().any(|m| *m) {
                continue;
            }
            let colour = renders.color(i);
            let rgb = image::RgbImage::from_fn(W, H, |x, y| {
                let c = colour[(y * W + x) as usize];
                image::Rgb([c[0], c[1], c[2]])
            });
            let Ok(map) = features.extract(crate::features::FeatureInput {
                rgb: &rgb,
                depth: Some(&depth),
                intrinsics: Some(&k),
                foreground: Some(&mask),
            }) else {
                continue;
            };
            let Ok(t) = crate::features::transfer::transfer(
                &reference.features,
                reference.keypoint_uv,
                &map,
                Some(&mask),
            ) else {
                continue;
            };
            let (u, v) = (t.uv.x.round() as i64, t.uv.y.round() as i64);
            if u < 0 || v < 0 || u >= W as i64 || v >= H as i64 {
                continue;
            }
            let z = depth.depth_m[(v as u32 * W + u as u32) as usize];
            if z <= 0.0 || best.as_ref().is_some_and(|b| b.similarity >= t.similarity) {
                continue;
            }
            let object_from_camera = view.camera_from_object.inverse();
            let point =
                object_from_camera.transform_point(k.unproject(Vec2::new(u as f32, v as f32), z));
            let ray = (point - object_from_camera.translation).normalize_or_zero();
            let r = RoiParams::from_centre_diameter(&bounds, point, 0.0);
            let per_box = |c: f32, size: f32| {
                if size > 0.0 {
                    (c * 0.5 * bounds.diagonal() / size) as f64
                } else {
                    0.0
                }
            };
            best = Some(KeypointOnModel {
                point,
                in_box: [r.mx as f64, r.my as f64, r.mz as f64],
                inward_box: [
                    per_box(ray.x, bounds.size.x),
                    per_box(ray.y, bounds.size.y),
                    per_box(ray.z, bounds.size.z),
                ],
                similarity: t.similarity,
                view: chunk_index * 8 + i,
            });
        }
    }
    Ok(best)
}
