//! The estimator: hypotheses around the ROI position → coarse scoring of all of them (one
//! render call, decimated mesh, small tiles) → refinement of the best few → rescoring at full
//! detail (up to [`EstimatorConfig::rescore_triangles`]) → `camera_from_object`, its score and
//! stage timings.

use super::crop::{CropConfig, CropWindow, ObservedCrop};
use super::hypotheses::{hypotheses, viewpoint_rotations};
use super::refine::{
    align_laterally, box_turns, half_turns, icp, local_search, nelder_mead, Hypothesis,
    PolishSolver, RefineConfig, RefineContext, Surface,
};
use super::score::{
    depth_offset, depth_offset_points, score_points, score_view_sampled, ScoreBreakdown,
    ScoreWeights, Sphere,
};
use super::viewmodel::{ViewModel, ViewModelConfig};
use super::PoseError;
use crate::geometry::{rotation_error_rad, Intrinsics, Pose};
use crate::mesh::{Bounds, Mesh};
use crate::perception::Observation;
use crate::render::{GpuMesh, RenderOptions, Renderer, Renders, View};
use crate::roi::{PartBox, RoiParams};
use crate::segment::Masks;
use glam::{Mat3, Vec2, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Every tunable of the estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EstimatorConfig {
    pub crop: CropConfig,
    /// Triangle budgets of the coarse and the refinement meshes; the rescoring uses the full
    /// mesh up to [`EstimatorConfig::rescore_triangles`].
    pub coarse_triangles: usize,
    pub refine_triangles: usize,
    /// The rescoring mesh's triangle budget, per pixel of the fine crop (`crop.fine_px`²):
    /// a (cropped) mesh over it is decimated to it for the rescoring too, and the per-pair
    /// results say so. 8 per pixel (73,728 triangles for the 96 px crop) leaves about 4
    /// camera-facing triangles per pixel even when the mesh fills the whole crop (about half
    /// of a closed mesh faces away), so the decimated render differs from the full one by
    /// less than a pixel; a scan of millions of triangles would otherwise take tens of
    /// seconds per image to rasterise on a CPU. 0 = always the full mesh.
    pub rescore_triangles_per_px: f32,
    /// Hypotheses refined after the coarse scoring.
    pub keep: usize,
    /// Kept hypotheses differ in rotation by at least this much (radians): the coarse score's
    /// best entries are often one rotation with and without its lateral shift, or neighbours of
    /// one wrong basin, and refining copies wastes the budget the right basin needs.
    pub keep_min_separation_rad: f32,
    /// The coarse score tolerates more depth error: hypotheses are up to ~30° off.
    pub coarse_score: ScoreWeights,
    pub fine_score: ScoreWeights,
    pub refine: RefineConfig,
    /// The rendered meshes keep only the model within this many ROI diameters of the ROI
    /// centre (0 = the whole model). The comparison looks inside the ROI sphere only; the
    /// rest of a deformable object is not where the scan has it, so rendering it there only
    /// hides the ROI behind a cable or a pouch that is elsewhere, and the triangle budgets of
    /// the decimated meshes go to the part being compared.
    pub mesh_crop_diameters: f32,
    /// With the rigid part's box as ROI (`--roi rigid-box`), crop the meshes to the box, grown
    /// by [`PART_BOX_MARGIN_M`], instead of the ROI's sphere ([`ObjectModel::for_roi`]).
    /// Off by default: on the development seeds it gains on pouches (their deformed top under
    /// the cap) and loses on cable-attached parts (why is not established); docs/design.md
    /// has the figures.
    pub crop_to_part_box: bool,
    /// The anchor's mask keeps only the pixels within this many ROI diameters of the
    /// keypoint's 3D point (`roi::within_reach`; 0 = the whole mask): the part compared
    /// cannot reach farther, and a mask that ran onto the flexible part would move p off it.
    pub anchor_reach_diameters: f32,
    /// Depth differences beyond this many ROI diameters are ignored when a coarse hypothesis's
    /// depth offset is estimated.
    pub offset_gate_diameters: f32,
    /// Lateral alignment of coarse hypotheses: a 3×3 grid of render shifts per entry
    /// (pixels of the coarse crop), each grid around the previous one's best; empty = none.
    pub coarse_shift_px: Vec<i32>,
    /// The coarse shift search scores every this-many-th pixel in x and y.
    pub coarse_shift_stride: usize,
    /// Only the best this-many hypotheses (by their unshifted score) get the coarse shift
    /// search; 0 = all. A recorded configuration without the field (a study's settings from
    /// before it existed) shifted all, and reads so.
    #[serde(default)]
    pub coarse_shift_keep: usize,
    /// What the coarse scoring and the refinement draw hypotheses from; the final rescoring
    /// always renders the mesh (at full detail up to its budget). A recorded configuration
    /// without the field (a study's settings from before it existed) drew from renders, and
    /// reads so.
    #[serde(default = "InnerLoop::recorded_before_points")]
    pub inner_loop: InnerLoop,
    pub view_model: ViewModelConfig,
    /// An articulated object's joint-state search after the free part's pose.
    pub joints: crate::pose::joints::JointSearchConfig,
    /// Which of the keypoint transfer's matches the pose stage is run from.
    #[serde(default = "KeypointChoice::recorded_before")]
    pub keypoints: KeypointChoice,
}

/// The pose stage judges between the keypoint transfer's best matches: each plausible match
/// whose descriptor similarity is within `similarity_window` of the first's (at most
/// `matches` of them) is segmented and posed, and the one of the highest
/// `score + similarity_weight · similarity` wins. The descriptor alone puts the keypoint on a
/// look-alike (a same-category distractor, a print repeated on the table) when its cosine is
/// a little higher there; the posed model's fit tells the two apart, and the similarity keeps
/// a far worse match from winning on a lucky fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct KeypointChoice {
    /// At most this many matches are posed (1 = the first only, as the paper does).
    pub matches: usize,
    /// Only matches within this cosine of the first's are posed.
    pub similarity_window: f32,
    /// Score points (percent of the crop) one unit of cosine similarity is worth.
    pub similarity_weight: f32,
    /// A pose scoring at least this is taken without posing the next matches (`null`: every
    /// match in the window is posed).
    pub accept_score: Option<f32>,
}

impl Default for KeypointChoice {
    /// Chosen on the development seeds (docs/design.md, "Keypoint matches judged by the pose").
    fn default() -> Self {
        KeypointChoice {
            matches: 5,
            similarity_window: 0.1,
            similarity_weight: 100.0,
            accept_score: Some(30.0),
        }
    }
}

impl KeypointChoice {
    /// What a recorded configuration without the field ran: the first match only.
    fn recorded_before() -> Self {
        KeypointChoice {
            matches: 1,
            ..Default::default()
        }
    }

    /// Whether a pose of this final score is taken without posing further matches.
    pub fn accepts(&self, score: f32) -> bool {
        self.accept_score.is_some_and(|a| score >= a)
    }

    /// The rank by which a posed match is chosen.
    pub fn merit(&self, score: f32, similarity: f32) -> f32 {
        score + self.similarity_weight * similarity
    }
}

/// The inner loop's drawing: GPU renders of the decimated meshes, or the sparse viewpoint
/// model splatted on the CPU (no render submissions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum InnerLoop {
    /// Points on a CPU rasteriser (lavapipe), renders on a real GPU.
    #[default]
    Auto,
    Points,
    Render,
}

impl InnerLoop {
    fn recorded_before_points() -> InnerLoop {
        InnerLoop::Render
    }

    /// What this choice draws from on an adapter that is (or is not) a CPU rasteriser:
    /// `Points` or `Render`, never `Auto`.
    pub fn resolved(self, cpu_adapter: bool) -> InnerLoop {
        match self {
            InnerLoop::Auto if cpu_adapter => InnerLoop::Points,
            InnerLoop::Auto => InnerLoop::Render,
            other => other,
        }
    }

    pub fn uses_points(self, cpu_adapter: bool) -> bool {
        self.resolved(cpu_adapter) == InnerLoop::Points
    }

    /// The name the command line and the configuration files use.
    pub fn name(self) -> &'static str {
        match self {
            InnerLoop::Auto => "auto",
            InnerLoop::Points => "points",
            InnerLoop::Render => "render",
        }
    }
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            crop: CropConfig::default(),
            coarse_triangles: 2000,
            refine_triangles: 2000,
            rescore_triangles_per_px: 8.0,
            keep: 8,
            keep_min_separation_rad: 0.4,
            coarse_score: ScoreWeights {
                depth_inlier_m: 0.015,
                free_space_margin_m: 0.015,
                ..ScoreWeights::default()
            },
            // The fine score keeps the default chroma floor (0.05). It was 0.1, chosen on a
            // demo card whose blank back outscored its printed front; measured since on the
            // development seeds (variant seeds 11 and 12, every test pair, 576, rigid-box ROI):
            // ground-truth rigid mask 0.05 484, 0.1 476, 0.2 480; built-in perception 0.05
            // 390, 0.1 389 (docs/design.md).
            fine_score: ScoreWeights {
                render_blur_px: 1,
                // Half the colour weight. First chosen on the demo's test split; measured
                // since on the development seeds (variant seeds 11 and 12, every 3rd test
                // pair, 192, rigid-box ROI, ground-truth rigid mask): 0 149, 0.375 151,
                // 0.75 157, 1.5 155, 3 143 (docs/design.md).
                colour_disagreement: 0.75,
                // The print's borders (ScoreWeights::colour_edges). Development seeds, every
                // test pair (576), rigid-box ROI, ground-truth rigid mask: off 449, 2 465,
                // 4 476, 8 468; with the built-in perception, every 3rd pair, off 122 and 4
                // 128 of 192 (docs/design.md).
                colour_edges: 4.0,
                ..ScoreWeights::default()
            },
            refine: RefineConfig::default(),
            mesh_crop_diameters: 0.75,
            crop_to_part_box: false,
            anchor_reach_diameters: 0.6,
            offset_gate_diameters: 0.5,
            coarse_shift_px: vec![6, 3],
            coarse_shift_stride: 2,
            // A quarter of the 252. On the development seeds (variant seeds 11 and 12, every
            // 3rd test pair, 192) 64 chose exactly what all 252 did (154 of 192, every
            // category the same) at 83 % of the pose time; 24 scored 153.
            coarse_shift_keep: 64,
            inner_loop: InnerLoop::Auto,
            keypoints: KeypointChoice::default(),
            view_model: ViewModelConfig::default(),
            joints: Default::default(),
        }
    }
}

impl EstimatorConfig {
    /// The configuration an articulated object is estimated with, in its pose stage and its
    /// joint search: the fine score is [`Self::articulated_fine_score`].
    pub fn articulated(&self) -> EstimatorConfig {
        EstimatorConfig {
            fine_score: self.articulated_fine_score(),
            ..self.clone()
        }
    }

    /// An articulated object's fine score: the colour edges weighted by
    /// `joints.colour_edges`, the chroma floor `joints.chroma_floor`.
    pub fn articulated_fine_score(&self) -> ScoreWeights {
        ScoreWeights {
            colour_edges: self.joints.colour_edges,
            chroma_floor: self.joints.chroma_floor,
            ..self.fine_score.clone()
        }
    }

    /// The joint search's score: the articulated fine score with the white balance bounded by
    /// `joints.white_balance_max_gain`.
    pub fn joint_score(&self) -> ScoreWeights {
        ScoreWeights {
            white_balance_max_gain: self.joints.white_balance_max_gain,
            ..self.articulated_fine_score()
        }
    }

    /// The configuration with its derived values filled in: a likelihood score's pose error
    /// left at 0 becomes its stage's. A coarse hypothesis is off by up to half the in-plane
    /// spacing of the hypotheses (π / 6), uniformly, so by that / √3 in RMS; a refined one by
    /// the search's last step (`refine.search_min_step_rad`).
    pub fn resolved(&self) -> EstimatorConfig {
        let mut c = self.clone();
        let coarse = &mut c.coarse_score.likelihood.pose_sigma_rad;
        if *coarse <= 0.0 {
            *coarse =
                std::f32::consts::PI / super::hypotheses::IN_PLANE_ROTATIONS as f32 / 3f32.sqrt();
        }
        if c.fine_score.likelihood.pose_sigma_rad <= 0.0 {
            c.fine_score.likelihood.pose_sigma_rad = c.refine.search_min_step_rad;
        }
        c
    }
}

/// How far the meshes cropped to a rigid part's box ([`ObjectModel::for_roi`]) reach beyond it
/// (metres): a box recorded to the millimetre still holds the part's faces on its sides
/// (a triangle with one vertex inside is kept whole anyway).
pub const PART_BOX_MARGIN_M: f32 = 0.002;

/// A mesh decimated to a budget: how many triangles it had and has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Decimation {
    pub from_triangles: usize,
    pub to_triangles: usize,
    pub budget: usize,
}

/// One object's meshes on one renderer.
pub struct ObjectModel {
    pub obj_id: u32,
    pub bounds: Bounds,
    pub coarse: GpuMesh,
    pub refine: GpuMesh,
    /// The rescoring mesh: the (cropped) mesh at full detail, or decimated to
    /// [`EstimatorConfig::rescore_triangles`] when it has more ([`Self::rescoring_decimated`]).
    pub full: GpuMesh,
    /// `Some` when the rescoring mesh was decimated: the crop's triangles and the kept ones.
    pub rescoring_decimated: Option<Decimation>,
    /// The ROI the meshes were cropped to (`EstimatorConfig::mesh_crop_diameters`); `None`:
    /// the whole model, usable with any ROI.
    pub cropped_for: Option<RoiParams>,
    /// The sparse viewpoint model of the same (cropped) mesh, when the inner loop uses points.
    pub points: Option<std::sync::Arc<ViewModel>>,
    /// The mesh the model was made from (whole), for crops to other ROIs.
    source: std::sync::Arc<Mesh>,
}

impl ObjectModel {
    /// Uploads the whole mesh and its two decimated copies (any ROI may use them).
    pub fn new(
        renderer: &mut Renderer,
        obj_id: u32,
        mesh: &Mesh,
        cfg: &EstimatorConfig,
    ) -> Result<ObjectModel, PoseError> {
        Self::for_roi(renderer, obj_id, mesh, None, None, cfg)
    }

    /// As [`ObjectModel::new`], with the meshes cropped to the sphere of
    /// `cfg.mesh_crop_diameters` ROI diameters around `roi`'s centre when `roi` is given (the
    /// estimates must then use that ROI), or, with `part_box` (`roi` then the rigid part's
    /// box), to that box grown by [`PART_BOX_MARGIN_M`]: the scan's flexible part next to the
    /// rigid one (a pouch's top under its cap, a cable's start) is elsewhere in a capture than
    /// the scan has it, so the comparison leaves it out. A crop that keeps nothing falls back
    /// to the whole mesh.
    pub fn for_roi(
        renderer: &mut Renderer,
        obj_id: u32,
        mesh: &Mesh,
        roi: Option<&RoiParams>,
        part_box: Option<&PartBox>,
        cfg: &EstimatorConfig,
    ) -> Result<ObjectModel, PoseError> {
        Self::build(
            renderer,
            obj_id,
            std::sync::Arc::new(mesh.clone()),
            None,
            roi,
            part_box,
            cfg,
        )
    }

    /// As [`ObjectModel::for_roi`] for one part of an object (an articulated object's anchor
    /// link, in the object frame): the ROI stays normalised to the whole object's `bounds`.
    pub fn for_part(
        renderer: &mut Renderer,
        obj_id: u32,
        part: &Mesh,
        bounds: Bounds,
        roi: Option<&RoiParams>,
        cfg: &EstimatorConfig,
    ) -> Result<ObjectModel, PoseError> {
        Self::build(
            renderer,
            obj_id,
            std::sync::Arc::new(part.clone()),
            Some(bounds),
            roi,
            None,
            cfg,
        )
    }

    /// The meshes of `source`, cropped to `part_box` (grown by [`PART_BOX_MARGIN_M`]) when
    /// given, else to the sphere of `cfg.mesh_crop_diameters` around `roi`'s centre.
    fn build(
        renderer: &mut Renderer,
        obj_id: u32,
        source: std::sync::Arc<Mesh>,
        bounds: Option<Bounds>,
        roi: Option<&RoiParams>,
        part_box: Option<&PartBox>,
        cfg: &EstimatorConfig,
    ) -> Result<ObjectModel, PoseError> {
        let mesh = source.as_ref();
        let bounds = bounds.unwrap_or_else(|| mesh.bounds());
        let cropped = roi.filter(|_| cfg.mesh_crop_diameters > 0.0).and_then(|r| {
            let part = match part_box {
                Some(b) => mesh.within_box(b.centre, b.half + Vec3::splat(PART_BOX_MARGIN_M)),
                None => mesh.within_sphere(
                    r.centre(&bounds),
                    cfg.mesh_crop_diameters * r.diameter(&bounds),
                ),
            };
            (!part.triangles.is_empty()).then_some((*r, part))
        });
        let (cropped_for, part) = match cropped {
            Some((r, part)) => (Some(r), part),
            None => (None, mesh.clone()),
        };
        let mut flat = part.clone();
        // Decimation keeps vertex colours, not textures; bake first so colour survives.
        flat.bake_texture_into_colors();
        // Over the rescoring budget, every mesh below comes from the decimated one: the
        // rescoring renders it, and simplifying it further is cheaper than the whole again.
        let budget = cfg.rescore_triangles();
        let (part, rescoring_decimated) = match budget {
            Some(budget) if part.triangles.len() > budget => {
                let from_triangles = part.triangles.len();
                flat = flat.simplified(budget);
                let decimation = Decimation {
                    from_triangles,
                    to_triangles: flat.triangles.len(),
                    budget,
                };
                (flat.clone(), Some(decimation))
            }
            _ => (part, None),
        };
        let coarse = flat.simplified(cfg.coarse_triangles);
        let coarse_gpu = renderer.upload(&coarse)?;
        // Equal budgets give the same mesh: upload it once.
        let refine_gpu = if cfg.refine_triangles == cfg.coarse_triangles {
            coarse_gpu.clone()
        } else {
            renderer.upload(&flat.simplified(cfg.refine_triangles))?
        };
        let points = cfg.inner_loop.uses_points(renderer.is_cpu()).then(|| {
            let (centre, d) = match &cropped_for {
                Some(r) => (r.centre(&bounds), r.diameter(&bounds)),
                None => (bounds.center(), bounds.diagonal()),
            };
            let spacing =
                ViewModel::spacing_for(d, cfg.crop.scale, cfg.crop.fine_px, &cfg.view_model);
            // Back faces are hidden where the mesh is consistently wound outwards (the crop's
            // cut does not open the real object).
            let two_sided = !crate::mesh::wound_outward(mesh);
            std::sync::Arc::new(ViewModel::build(
                &part,
                centre,
                spacing,
                two_sided,
                renderer.config(),
                &cfg.view_model,
            ))
        });
        Ok(ObjectModel {
            obj_id,
            bounds,
            coarse: coarse_gpu,
            refine: refine_gpu,
            full: renderer.upload(&part)?,
            rescoring_decimated,
            cropped_for,
            points,
            source,
        })
    }

    /// What the inner loop draws for a ROI of diameter `roi_diameter_m`: the viewpoint model
    /// when there is one dense enough for that ROI's crop (an uncropped model's points are
    /// spaced for the whole box), else `gpu`.
    pub fn inner_surface<'a>(
        &'a self,
        gpu: &'a GpuMesh,
        roi_diameter_m: f32,
        cfg: &EstimatorConfig,
    ) -> Surface<'a> {
        let needed = ViewModel::spacing_for(
            roi_diameter_m,
            cfg.crop.scale,
            cfg.crop.fine_px,
            &cfg.view_model,
        );
        match &self.points {
            Some(p) if p.spacing_m <= 1.5 * needed => Surface::Points(p),
            _ => Surface::Mesh(gpu),
        }
    }

    /// This object's meshes cropped to `roi` (as [`ObjectModel::for_roi`]), e.g. for one
    /// training trial's ROI.
    pub fn cropped_to(
        &self,
        renderer: &mut Renderer,
        roi: &RoiParams,
        cfg: &EstimatorConfig,
    ) -> Result<ObjectModel, PoseError> {
        Self::build(
            renderer,
            self.obj_id,
            self.source.clone(),
            Some(self.bounds),
            Some(roi),
            None,
            cfg,
        )
    }
}

impl EstimatorConfig {
    /// The rescoring mesh's triangle budget (`rescore_triangles_per_px` · `crop.fine_px`²);
    /// `None`: no budget.
    pub fn rescore_triangles(&self) -> Option<usize> {
        let px = self.crop.fine_px as f32;
        let budget = (self.rescore_triangles_per_px * px * px).ceil();
        (budget >= 1.0).then_some(budget as usize)
    }

    /// How far from the keypoint the anchor's mask may reach for this ROI (metres; 0 = no
    /// limit).
    pub fn anchor_reach_m(&self, roi: &RoiParams, bounds: &Bounds) -> f32 {
        self.anchor_reach_diameters.max(0.0) * roi.diameter(bounds)
    }
}

/// The anchor from a segmenter's mask and the keypoint it was prompted with: the mask cut to
/// `reach_m` around the keypoint ([`EstimatorConfig::anchor_reach_m`]), and its p (PartPose
/// III-C). With no reach (or a cut that keeps no usable region), the mask's own p.
pub fn anchor_from_mask(
    mask: &[bool],
    keypoint_uv: Vec2,
    depth: &crate::dataset::DepthImage,
    k: &Intrinsics,
    reach_m: f32,
    position: &crate::roi::PositionConfig,
) -> Result<(Vec3, Vec<bool>), crate::roi::RoiError> {
    if reach_m > 0.0 {
        let near = crate::roi::within_reach(mask, depth, k, keypoint_uv, reach_m);
        if near.iter().any(|m| *m) {
            if let Ok(pos) = crate::roi::position(&near, depth, k, position) {
                return Ok((pos.p_camera, near));
            }
        }
    }
    let pos = crate::roi::position(mask, depth, k, position)?;
    Ok((pos.p_camera, mask.to_vec()))
}

/// Where the ROI is in the image: its camera-frame position and, for the silhouette term, the
/// observed mask it came from.
#[derive(Debug, Clone, Copy)]
pub struct Anchor<'a> {
    pub p_camera: Vec3,
    pub mask: Option<&'a [bool]>,
}

/// Milliseconds per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PoseTimes {
    pub crop_ms: f64,
    pub coarse_ms: f64,
    /// Refinement, split into its ICP and rotation-search parts.
    pub refine_ms: f64,
    pub icp_ms: f64,
    /// The first lateral alignment, the box turns and the score-driven search (`align_ms`,
    /// `box_turns_ms`, `local_search_ms`); the polish after the last ICP (`polish_ms`) is in
    /// `refine_ms` only.
    pub search_ms: f64,
    pub align_ms: f64,
    pub box_turns_ms: f64,
    pub local_search_ms: f64,
    pub polish_ms: f64,
    /// The final rescoring, split into the winner's half turns, the full-detail renders and
    /// the settle.
    pub rescore_ms: f64,
    pub final_turns_ms: f64,
    pub final_renders_ms: f64,
    /// The settle of the near-best basins ([`RefineConfig::settle_basins`]) with its
    /// full-detail renders, in `rescore_ms`.
    #[serde(default)]
    pub settle_ms: f64,
    pub total_ms: f64,
}

impl std::ops::AddAssign for PoseTimes {
    /// The time of two runs of the pose stage (one per keypoint match posed).
    fn add_assign(&mut self, o: PoseTimes) {
        self.crop_ms += o.crop_ms;
        self.coarse_ms += o.coarse_ms;
        self.refine_ms += o.refine_ms;
        self.icp_ms += o.icp_ms;
        self.search_ms += o.search_ms;
        self.align_ms += o.align_ms;
        self.box_turns_ms += o.box_turns_ms;
        self.local_search_ms += o.local_search_ms;
        self.polish_ms += o.polish_ms;
        self.rescore_ms += o.rescore_ms;
        self.final_turns_ms += o.final_turns_ms;
        self.final_renders_ms += o.final_renders_ms;
        self.settle_ms += o.settle_ms;
        self.total_ms += o.total_ms;
    }
}

/// The estimate for one (image, object).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseEstimate {
    pub camera_from_object: Pose,
    pub score: f32,
    pub breakdown: ScoreBreakdown,
    pub hypotheses: usize,
    pub refined: usize,
    pub times: PoseTimes,
    /// The kept coarse hypotheses (after the depth offset) and their coarse scores, best first.
    #[serde(skip)]
    pub coarse: Vec<(Pose, f32)>,
    /// Every refined hypothesis with its full-detail score, in coarse order, then the final
    /// half turns and the settled poses in the order they were added.
    #[serde(skip)]
    pub candidates: Vec<(Pose, f32)>,
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// The whole-object baseline's anchor (FoundationPose's way): SAM's largest mask (index 2),
/// p at its bounding box's centre and the mask's median depth. Returns p and the mask.
pub fn anchor_whole_object(
    masks: &Masks,
    depth: &crate::dataset::DepthImage,
    k: &Intrinsics,
) -> Result<(Vec3, Vec<bool>), PoseError> {
    let mask: Vec<bool> = masks.masks[2].iter().map(|v| *v > 0.5).collect();
    let w = masks.width as usize;
    if mask.len() != depth.depth_m.len() {
        return Err(PoseError::SizeMismatch {
            got_w: masks.width,
            got_h: masks.height,
            want_w: depth.width,
            want_h: depth.height,
        });
    }
    let (mut lo, mut hi) = (Vec2::splat(f32::MAX), Vec2::splat(f32::MIN));
    let mut zs = Vec::new();
    for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        let uv = Vec2::new((i % w) as f32, (i / w) as f32);
        lo = lo.min(uv);
        hi = hi.max(uv);
        let z = depth.depth_m[i];
        if z > 0.0 && z.is_finite() {
            zs.push(z);
        }
    }
    if zs.is_empty() {
        return Err(PoseError::EmptyObjectMask);
    }
    let mid = zs.len() / 2;
    let (_, z, _) = zs.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    Ok((k.unproject((lo + hi) * 0.5, *z), mask))
}

/// Estimates the object's pose in one image from the ROI's position.
pub fn estimate(
    renderer: &mut Renderer,
    model: &ObjectModel,
    obs: Observation<'_>,
    anchor: &Anchor<'_>,
    roi: &RoiParams,
    cfg: &EstimatorConfig,
) -> Result<PoseEstimate, PoseError> {
    let rotations = viewpoint_rotations();
    estimate_with(renderer, model, obs, anchor, roi, cfg, &rotations)
}

/// As [`estimate`], with the hypotheses' rotations given (the 252 of [`viewpoint_rotations`]
/// normally; a tracker passes its own).
pub fn estimate_with(
    renderer: &mut Renderer,
    model: &ObjectModel,
    obs: Observation<'_>,
    anchor: &Anchor<'_>,
    roi: &RoiParams,
    cfg: &EstimatorConfig,
    rotations: &[Mat3],
) -> Result<PoseEstimate, PoseError> {
    let started = Instant::now();
    if let Some(model_roi) = model.cropped_for {
        if model_roi != *roi {
            return Err(PoseError::ModelRoiMismatch {
                model: model_roi,
                asked: *roi,
            });
        }
    }
    let mut times = PoseTimes::default();
    let k = obs.intrinsics;
    let p = anchor.p_camera;
    let o = roi.centre(&model.bounds);
    let d = roi.diameter(&model.bounds).max(1e-3);
    let obs_fine = fine_crop(obs, anchor, roi, &model.bounds, cfg)?;
    let fine_window = obs_fine.window;
    // The search needs no more pixels than the sensor has: crops larger than the window's
    // side in sensor pixels only repeat pixels (nearest-neighbour resampling). The final
    // rescoring keeps the fine crop.
    let native = cfg.crop.native_px(fine_window.side_px);
    let coarse_window = fine_window.resized(k, cfg.crop.coarse_px.min(native));
    let inner_px = cfg.crop.fine_px.min(native);
    let obs_inner = if inner_px < cfg.crop.fine_px {
        let mut c = ObservedCrop::new(
            &fine_window.resized(k, inner_px),
            k,
            obs.rgb,
            obs.depth,
            anchor.mask,
            &cfg.crop,
        )?;
        c.anchor_at(p, cfg.fine_score.roi_radius_scale * d);
        Some(c)
    } else {
        None
    };
    // Pixel steps of the shift searches were set for full-size crops.
    let scaled = |steps: &[i32], full: u32, px: u32| -> Vec<i32> {
        let mut out: Vec<i32> = steps
            .iter()
            .map(|&s| ((s as f32 * px as f32 / full as f32).round() as i32).max(1))
            .collect();
        out.dedup();
        out
    };
    let mut scaled_cfg = cfg.resolved();
    scaled_cfg.refine.align_shift_px =
        scaled(&cfg.refine.align_shift_px, cfg.crop.fine_px, inner_px);
    scaled_cfg.coarse_shift_px = scaled(
        &cfg.coarse_shift_px,
        cfg.crop.coarse_px,
        coarse_window.size(),
    );
    let cfg = &scaled_cfg;
    let mut obs_coarse = ObservedCrop::new(
        &coarse_window,
        k,
        obs.rgb,
        obs.depth,
        anchor.mask,
        &cfg.crop,
    )?;
    obs_coarse.anchor_at(p, cfg.coarse_score.roi_radius_scale * d);
    times.crop_ms = ms(started);

    // Coarse: every hypothesis in one call.
    let t0 = Instant::now();
    let initial = hypotheses(rotations, p, o);
    let views: Vec<View> = initial
        .iter()
        .map(|pose| View {
            camera_from_object: *pose,
            intrinsics: coarse_window.intrinsics,
        })
        .collect();
    // The hypotheses drawn once: every view's tile, or the points each view projects.
    enum Drawn<'a> {
        Tiles(Renders),
        Points(&'a ViewModel),
    }
    let drawn = match model.inner_surface(&model.coarse, d, cfg) {
        Surface::Points(vm) => Drawn::Points(vm),
        surface => Drawn::Tiles(surface.draw(renderer, &views, RenderOptions::default())?),
    };
    let sphere = Sphere {
        centre: p,
        radius: cfg.coarse_score.roi_radius_scale * d,
    };
    let gate = cfg.offset_gate_diameters * d;
    let ray = p / p.z;
    // Each hypothesis's depth offset along p's ray and its score there, unshifted.
    let offsets: Vec<f32> = (0..initial.len())
        .into_par_iter()
        .map(|i| match &drawn {
            Drawn::Tiles(r) => depth_offset(&obs_coarse, r, i, &sphere, gate),
            Drawn::Points(vm) => depth_offset_points(&obs_coarse, vm, &initial[i], &sphere, gate),
        })
        .collect();
    // View i with its depth moved by `offset` along p's ray and shifted by `s` crop pixels,
    // scored on every `stride`-th pixel.
    let score_at = |i: usize, s: [i32; 2], sph: &Sphere, stride: usize| match &drawn {
        Drawn::Tiles(r) => score_view_sampled(
            &obs_coarse,
            r,
            i,
            sph,
            offsets[i],
            s,
            stride,
            &cfg.coarse_score,
        ),
        Drawn::Points(vm) => {
            let mut pose = initial[i];
            pose.translation += ray * offsets[i] + (sph.centre - sphere.centre);
            score_points(
                &obs_coarse,
                vm,
                &pose,
                sph,
                vm.budget(stride),
                &cfg.coarse_score,
            )
        }
    };
    let mut scored: Vec<Hypothesis> = (0..initial.len())
        .into_par_iter()
        .map(|i| {
            let mut pose = initial[i];
            // Moving along p's ray by `offset` in depth keeps the projection of the ROI centre.
            pose.translation += ray * offsets[i];
            Hypothesis {
                pose,
                score: score_at(i, [0, 0], &sphere, 1),
                step_rad: cfg.refine.search_step_rad,
            }
        })
        .collect();
    // Lateral alignment by shifting the render (no new render): perception's p is off the
    // part's centre by several millimetres, which would otherwise decide the ranking. Two 3×3
    // grids, the second around the first's best; for the best `coarse_shift_keep` unshifted
    // hypotheses (0: all).
    let mut order: Vec<usize> = (0..initial.len()).collect();
    order.sort_by(|&a, &b| scored[b].score.score.total_cmp(&scored[a].score.score));
    if cfg.coarse_shift_keep > 0 {
        order.truncate(cfg.coarse_shift_keep);
    }
    let kc = coarse_window.intrinsics;
    let shifted: Vec<Hypothesis> = order
        .into_par_iter()
        .filter_map(|i| {
            let z = p.z + offsets[i];
            let moved = |s: [i32; 2]| {
                let delta = Vec3::new(s[0] as f32 * z / kc.fx, s[1] as f32 * z / kc.fy, 0.0);
                (
                    delta,
                    Sphere {
                        centre: sphere.centre + delta,
                        radius: sphere.radius,
                    },
                )
            };
            let mut best: Option<([i32; 2], ScoreBreakdown)> = None;
            for step in cfg.coarse_shift_px.iter().copied().filter(|s| *s > 0) {
                let centre = best.map_or([0, 0], |b| b.0);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let s = [centre[0] + dx * step, centre[1] + dy * step];
                        if s != centre || best.is_none() {
                            let sc = score_at(i, s, &moved(s).1, cfg.coarse_shift_stride);
                            if best.is_none_or(|b| sc.score > b.1.score) {
                                best = Some((s, sc));
                            }
                        }
                    }
                }
            }
            // Both compete: the shift rescues an off-centre anchor, but lets wrong rotations
            // buy agreement too (a thin tag's mirror image), so the unshifted one stays.
            let (shift, score) = best.filter(|b| b.0 != [0, 0])?;
            let mut h = scored[i];
            h.pose.translation += moved(shift).0;
            h.score = score;
            Some(h)
        })
        .collect();
    scored.extend(shifted);
    scored.sort_by(|a, b| b.score.score.total_cmp(&a.score.score));
    let mut scored = select_diverse(scored, cfg.keep.max(1), cfg.keep_min_separation_rad);
    let coarse: Vec<(Pose, f32)> = scored.iter().map(|h| (h.pose, h.score.score)).collect();
    times.coarse_ms = ms(t0);

    // Refine: ICP, rotation search, ICP again.
    let t0 = Instant::now();
    let radius = cfg.fine_score.roi_radius_scale * d;
    let ctx = RefineContext {
        obs: obs_inner.as_ref().unwrap_or(&obs_fine),
        surface: model.inner_surface(&model.refine, d, cfg),
        roi_centre_model: o,
        radius_m: radius,
        weights: &cfg.fine_score,
        every_point: false,
    };
    icp(
        renderer,
        &ctx,
        &mut scored,
        cfg.refine.icp_iterations,
        &cfg.refine,
    )?;
    times.icp_ms = ms(t0);
    let t1 = Instant::now();
    align_laterally(
        renderer,
        &ctx,
        &mut scored,
        &cfg.refine.align_shift_px,
        cfg.refine.align_stride,
    )?;
    scored.sort_by(|a, b| b.score.score.total_cmp(&a.score.score));
    times.align_ms = ms(t1);
    let t2 = Instant::now();
    if cfg.refine.flip_hypotheses > 0 {
        let mut flipped: Vec<Hypothesis> = scored
            .iter()
            .take(cfg.refine.flip_hypotheses)
            .flat_map(|h| {
                box_turns(&h.pose, o)
                    .into_iter()
                    .map(|pose| Hypothesis { pose, ..*h })
            })
            .collect();
        align_fit_align(renderer, &ctx, &mut flipped, cfg)?;
        flipped.sort_by(|a, b| b.score.score.total_cmp(&a.score.score));
        scored.truncate(cfg.refine.search_hypotheses.max(1));
        scored.extend(select_diverse(
            flipped,
            cfg.refine.flip_keep,
            cfg.keep_min_separation_rad,
        ));
    } else {
        scored.truncate(cfg.refine.search_hypotheses.max(1));
    }
    times.box_turns_ms = ms(t2);
    let t2 = Instant::now();
    if cfg.refine.search_rounds > 0 {
        local_search(renderer, &ctx, &mut scored, &cfg.refine)?;
    }
    times.local_search_ms = ms(t2);
    times.search_ms = ms(t1);
    let t1 = Instant::now();
    icp(
        renderer,
        &ctx,
        &mut scored,
        cfg.refine.final_icp_iterations,
        &cfg.refine,
    )?;
    times.icp_ms += ms(t1);
    let t1 = Instant::now();
    if cfg.refine.polish_keep > 0 && cfg.refine.polish_rounds > 0 {
        rescore_sorted(renderer, &ctx, &mut scored)?;
        let mut polished = select_diverse(
            scored.clone(),
            cfg.refine.polish_keep,
            cfg.keep_min_separation_rad,
        );
        icp(
            renderer,
            &ctx,
            &mut polished,
            cfg.refine.flip_icp_iterations,
            &cfg.refine,
        )?;
        polish(
            renderer,
            &ctx,
            &mut polished,
            cfg.refine.polish_rounds,
            &cfg.refine,
        )?;
        scored.extend(polished);
    }
    times.polish_ms = ms(t1);
    times.refine_ms = ms(t0);

    // Rescore at full detail.
    let t0 = Instant::now();
    let full = RefineContext {
        obs: &obs_fine,
        surface: Surface::Mesh(&model.full),
        ..ctx
    };
    let mut poses: Vec<Pose> = scored.iter().map(|h| h.pose).collect();
    let mut finals = full.score_all(renderer, &poses)?;
    times.final_renders_ms = ms(t0);
    let mut best = (0..poses.len())
        .max_by(|&a, &b| finals[a].score.total_cmp(&finals[b].score))
        .ok_or(PoseError::NoHypothesis)?;
    if cfg.refine.final_half_turns {
        // A part's half turn in place covers about the same volume, so the turn of a pose
        // that fits the depth nearly fits it too; aligned as the refiner's box turns are and
        // polished, the full-detail score (colour, silhouette) tells the two apart.
        let mut turned: Vec<Hypothesis> = half_turns(&poses[best], o)
            .into_iter()
            .map(|pose| Hypothesis { pose, ..scored[0] })
            .collect();
        align_fit_align(renderer, &ctx, &mut turned, cfg)?;
        if cfg.refine.final_half_turn_rounds > 0 {
            let rounds = cfg.refine.final_half_turn_rounds;
            polish(renderer, &ctx, &mut turned, rounds, &cfg.refine)?;
        }
        let turns: Vec<Pose> = turned.iter().map(|h| h.pose).collect();
        let t1 = Instant::now();
        let scores = full.score_all(renderer, &turns)?;
        times.final_renders_ms += ms(t1);
        add_candidates(&mut poses, &mut finals, &mut best, turns, scores);
    }
    let t1 = Instant::now();
    if cfg.refine.settle_basins > 1 {
        settle(
            renderer,
            &ctx,
            &full,
            &mut poses,
            &mut finals,
            &mut best,
            cfg,
        )?;
    }
    times.settle_ms = ms(t1);
    times.rescore_ms = ms(t0);
    times.final_turns_ms = times.rescore_ms - times.final_renders_ms - times.settle_ms;
    // A pose from (almost) no compared pixels is the hypotheses' order, not a measurement.
    let needed = cfg.refine.min_correspondences;
    if finals[best].rendered < needed as f32 {
        return Err(PoseError::NothingCompared {
            pixels: finals[best].rendered,
            needed,
        });
    }
    times.total_ms = ms(started);
    Ok(PoseEstimate {
        camera_from_object: poses[best],
        score: finals[best].score,
        breakdown: finals[best],
        hypotheses: initial.len(),
        refined: poses.len(),
        times,
        coarse,
        candidates: poses
            .iter()
            .copied()
            .zip(finals.iter().map(|s| s.score))
            .collect(),
    })
}

/// Appends rescored candidates to the final choice's, `best` following the highest score.
fn add_candidates(
    poses: &mut Vec<Pose>,
    finals: &mut Vec<ScoreBreakdown>,
    best: &mut usize,
    new: Vec<Pose>,
    scores: Vec<ScoreBreakdown>,
) {
    for (pose, score) in new.into_iter().zip(scores) {
        poses.push(pose);
        finals.push(score);
        if score.score > finals[*best].score {
            *best = finals.len() - 1;
        }
    }
}

/// The settle ([`RefineConfig::settle_basins`]): the near-best basins of the final choice
/// ([`basins_to_settle`]) searched again from every visible point of the viewpoint model, in
/// `ctx`'s crop, and rescored by `full`; nothing with renders in the inner loop.
fn settle(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    full: &RefineContext<'_>,
    poses: &mut Vec<Pose>,
    finals: &mut Vec<ScoreBreakdown>,
    best: &mut usize,
    cfg: &EstimatorConfig,
) -> Result<(), PoseError> {
    let Surface::Points(vm) = ctx.surface else {
        return Ok(());
    };
    let scores: Vec<f32> = finals.iter().map(|f| f.score).collect();
    let chosen = basins_to_settle(poses, &scores, *best, vm.budget(1), cfg);
    if chosen.len() < 2 {
        return Ok(());
    }
    let every = RefineContext {
        every_point: true,
        ..*ctx
    };
    let starts: Vec<Pose> = chosen.iter().map(|&i| poses[i]).collect();
    let mut settled: Vec<Hypothesis> = starts
        .iter()
        .zip(every.score_all(renderer, &starts)?)
        .map(|(&pose, score)| Hypothesis {
            pose,
            score,
            step_rad: cfg.refine.settle_step_rad,
        })
        .collect();
    let search = RefineConfig {
        search_rounds: cfg.refine.settle_rounds,
        search_min_step_rad: cfg.refine.settle_min_step_rad,
        ..cfg.refine.clone()
    };
    local_search(renderer, &every, &mut settled, &search)?;
    let moved: Vec<Pose> = settled.iter().map(|h| h.pose).collect();
    let scores = full.score_all(renderer, &moved)?;
    add_candidates(poses, finals, best, moved, scores);
    Ok(())
}

/// The candidates the final settle searches again ([`RefineConfig::settle_basins`]): the best
/// and the next distinct ones (farther than `keep_min_separation_rad` or 10 mm from those
/// taken) whose full-detail `scores` lie within the points' sampling error of the best's,
/// |score| / √`points` (`points`: the viewpoint model's points per score). The search and
/// the polish chose each basin's pose with scores of that many points, so such basins are not
/// yet told apart; farther ones the rescoring already has.
fn basins_to_settle(
    poses: &[Pose],
    scores: &[f32],
    best: usize,
    points: usize,
    cfg: &EstimatorConfig,
) -> Vec<usize> {
    let top = scores[best];
    let margin = top.abs() / (points.max(1) as f32).sqrt();
    let mut order: Vec<usize> = (0..poses.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let mut chosen: Vec<usize> = Vec::new();
    for i in order {
        if chosen.len() >= cfg.refine.settle_basins || scores[i] < top - margin {
            break;
        }
        let distinct = chosen
            .iter()
            .all(|&j| distinct_basins(&poses[i], &poses[j], cfg.keep_min_separation_rad));
        if distinct {
            chosen.push(i);
        }
    }
    chosen
}

/// Whether two poses lie in different basins of the final choice: turned apart by more than
/// `min_rad` (`keep_min_separation_rad`) or more than [`DISTINCT_BASIN_M`] apart.
fn distinct_basins(a: &Pose, b: &Pose, min_rad: f32) -> bool {
    rotation_error_rad(&a.rotation, &b.rotation) > min_rad
        || (a.translation - b.translation).length() > DISTINCT_BASIN_M
}

/// How far apart (m) two poses of the final choice must be to count as different basins when
/// they are not turned apart: 10 mm, a third of the 30 mm success threshold.
const DISTINCT_BASIN_M: f32 = 0.01;

impl PoseEstimate {
    /// The runner-up: the best-scoring final candidate in another basin than the estimate
    /// ([`distinct_basins`] with `min_rad`, `keep_min_separation_rad`), with its full-detail
    /// score. How far its score is below the estimate's says how ambiguous the image left the
    /// choice (a half turn of a near-symmetric part scores within tenths of a point).
    pub fn runner_up(&self, min_rad: f32) -> Option<(Pose, f32)> {
        self.candidates
            .iter()
            .filter(|(p, _)| distinct_basins(p, &self.camera_from_object, min_rad))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .copied()
    }
}

/// The polish: `rounds` of the configured solver from half the search's first step, the
/// hypotheses scored and sorted first.
fn polish(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    hyps: &mut [Hypothesis],
    rounds: usize,
    refine: &RefineConfig,
) -> Result<(), PoseError> {
    rescore_sorted(renderer, ctx, hyps)?;
    for h in hyps.iter_mut() {
        h.step_rad = 0.5 * refine.search_step_rad;
    }
    let search = RefineConfig {
        search_rounds: rounds,
        ..refine.clone()
    };
    match refine.polish_solver {
        PolishSolver::Search => local_search(renderer, ctx, hyps, &search),
        PolishSolver::NelderMead => nelder_mead(renderer, ctx, hyps, &search),
    }
}

/// Scores the hypotheses on the context and sorts them best first.
fn rescore_sorted(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    hyps: &mut [Hypothesis],
) -> Result<(), PoseError> {
    let poses: Vec<Pose> = hyps.iter().map(|h| h.pose).collect();
    for (h, s) in hyps.iter_mut().zip(ctx.score_all(renderer, &poses)?) {
        h.score = s;
    }
    hyps.sort_by(|a, b| b.score.score.total_cmp(&a.score.score));
    Ok(())
}

/// The best `keep` of `sorted` (best first) whose rotations are pairwise at least `min_rad`
/// apart; filled up with the best of the rest when there are not enough distinct ones.
fn select_diverse(sorted: Vec<Hypothesis>, keep: usize, min_rad: f32) -> Vec<Hypothesis> {
    let mut kept: Vec<Hypothesis> = Vec::with_capacity(keep);
    let mut rest = Vec::new();
    for h in sorted {
        if kept.len() >= keep {
            break;
        }
        let distinct = kept.iter().all(|k| {
            crate::geometry::rotation_error_rad(&k.pose.rotation, &h.pose.rotation) >= min_rad
        });
        if distinct {
            kept.push(h);
        } else {
            rest.push(h);
        }
    }
    let missing = keep.saturating_sub(kept.len());
    kept.extend(rest.into_iter().take(missing));
    kept
}

/// Turned candidates: aligned across the image, fitted by ICP, aligned again. Turned about a
/// misplaced ROI centre a pose is off along the part, and point-to-plane ICP cannot slide a
/// flat part along itself, so the alignment comes first.
fn align_fit_align(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    hyps: &mut [Hypothesis],
    cfg: &EstimatorConfig,
) -> Result<(), PoseError> {
    let r = &cfg.refine;
    align_laterally(renderer, ctx, hyps, &r.align_shift_px, r.align_stride)?;
    icp(renderer, ctx, hyps, r.flip_icp_iterations, r)?;
    align_laterally(renderer, ctx, hyps, &r.align_shift_px, r.align_stride)
}

/// The fine crop around the anchor, with its anchored pixels marked: what refinement and the
/// final rescoring compare against.
pub fn fine_crop(
    obs: Observation<'_>,
    anchor: &Anchor<'_>,
    roi: &RoiParams,
    bounds: &Bounds,
    cfg: &EstimatorConfig,
) -> Result<ObservedCrop, PoseError> {
    let k = obs.intrinsics;
    let d = roi.diameter(bounds).max(1e-3);
    let window = CropWindow::around(k, anchor.p_camera, d, cfg.crop.scale, cfg.crop.fine_px)?;
    let mut crop = ObservedCrop::new(&window, k, obs.rgb, obs.depth, anchor.mask, &cfg.crop)?;
    crop.anchor_at(anchor.p_camera, cfg.fine_score.roi_radius_scale * d);
    Ok(crop)
}

/// Scores given poses as the final rescoring does (fine crop, full mesh, fine weights), e.g.
/// the ground truth against an estimate.
pub fn score_poses(
    renderer: &mut Renderer,
    model: &ObjectModel,
    obs: Observation<'_>,
    anchor: &Anchor<'_>,
    roi: &RoiParams,
    cfg: &EstimatorConfig,
    poses: &[Pose],
) -> Result<Vec<ScoreBreakdown>, PoseError> {
    let cfg = &cfg.resolved();
    let d = roi.diameter(&model.bounds).max(1e-3);
    let crop = fine_crop(obs, anchor, roi, &model.bounds, cfg)?;
    let ctx = RefineContext {
        obs: &crop,
        surface: Surface::Mesh(&model.full),
        roi_centre_model: roi.centre(&model.bounds),
        radius_m: cfg.fine_score.roi_radius_scale * d,
        weights: &cfg.fine_score,
        every_point: false,
    };
    ctx.score_all(renderer, poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_distinct_basins_within_the_points_sampling_error_are_settled() {
        let at = |x: f32, turn: f32| Pose::new(Mat3::from_rotation_z(turn), Vec3::new(x, 0.0, 0.5));
        // A pose 50 mm off 1.7 points behind the best (index 2, score 40), a near copy of the
        // best, a half turn 1.5 behind and a pose 200 mm off 5 behind.
        let poses = [
            at(0.05, 0.0),
            at(0.002, 0.01),
            at(0.0, 0.0),
            at(0.0, std::f32::consts::PI),
            at(0.2, 0.0),
        ];
        let scores = [38.3, 39.9, 40.0, 38.5, 35.0];
        let cfg = EstimatorConfig::default();
        // 500 points: 40 / √500 = 1.79 points.
        assert_eq!(basins_to_settle(&poses, &scores, 2, 500, &cfg), vec![2, 3]);
        // 2000 points: 0.89 points, and nothing but the best is that close.
        assert_eq!(basins_to_settle(&poses, &scores, 2, 2000, &cfg), vec![2]);
        let three = EstimatorConfig {
            refine: RefineConfig {
                settle_basins: 3,
                ..cfg.refine.clone()
            },
            ..cfg.clone()
        };
        assert_eq!(
            basins_to_settle(&poses, &scores, 2, 500, &three),
            vec![2, 3, 0]
        );
    }

    #[test]
    fn the_runner_up_is_the_best_candidate_in_another_basin() {
        let at = |x: f32, turn: f32| Pose::new(Mat3::from_rotation_z(turn), Vec3::new(x, 0.0, 0.5));
        let best = at(0.0, 0.0);
        let estimate = |candidates: Vec<(Pose, f32)>| PoseEstimate {
            camera_from_object: best,
            score: 40.0,
            breakdown: ScoreBreakdown::default(),
            hypotheses: 252,
            refined: candidates.len(),
            times: PoseTimes::default(),
            coarse: Vec::new(),
            candidates,
        };
        // The estimate itself, a copy 5 mm and 0.1 rad off (the same basin), a half turn
        // 0.3 points behind and a pose 50 mm off 2 points behind.
        let e = estimate(vec![
            (best, 40.0),
            (at(0.005, 0.1), 39.95),
            (at(0.0, std::f32::consts::PI), 39.7),
            (at(0.05, 0.0), 38.0),
        ]);
        let (pose, score) = e.runner_up(0.4).unwrap();
        assert_eq!(score, 39.7);
        assert!(rotation_error_rad(&pose.rotation, &best.rotation) > 3.1);
        // With only the estimate's own basin there is none.
        let alone = estimate(vec![(best, 40.0), (at(0.005, 0.1), 39.95)]);
        assert!(alone.runner_up(0.4).is_none());
    }
}
