//! The joint-state search: given the free (anchor) part's pose from the pose stage, every
//! movable joint's state is found by render-and-compare over the joint's range, then the
//! anchor's pose and all states are refined together.
//!
//! Each link is rendered on its own (its decimated mesh, uploaded once per object) at the poses
//! the candidate states give it, all candidates of a step in one render call per link; the
//! links' tiles are composited by depth (so one part occludes another as in the capture) and
//! the composite is scored with the pose stage's fine score over the object's bounding
//! sphere, in a crop around the whole object. The object frame's pose follows from the
//! held link's: `camera_from_object(q) = camera_from_held · held_from_object(q)`.

use super::score::{score_points_composite, score_view, Sphere};
use super::viewmodel::{ViewModel, ViewModelConfig};
use super::{CropConfig, CropWindow, ObservedCrop, PoseError, ScoreWeights};
use crate::articulated::{Articulated, ArticulatedError, Joint};
use crate::geometry::Pose;
use crate::mesh::Bounds;
use crate::perception::Observation;
use crate::render::{GpuMesh, RenderOptions, Renderer, Renders, View};
use glam::{Mat3, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Every tunable of the joint search.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JointSearchConfig {
    /// Run the joint search after the pose stage (false: an articulated object is estimated
    /// as a rigid one from its reference model, and its results carry no joint states).
    pub enabled: bool,
    /// States tried, evenly over the limits, in a joint's coarse sweep.
    pub sweep_states: usize,
    /// Also start from each held link turned half a turn about each axis of its box (a box
    /// turned end to end, a flat part flipped: what the pose stage's own turns judged on the
    /// reference model may get wrong).
    pub half_turns: bool,
    /// With `half_turns`, an elongated held link (`elongated_aspect`) is also turned about
    /// pivots on its longest box axis, at these fractions of its length either side of its
    /// centre (a pliers' half turned about its grip). Empty (a recorded configuration without
    /// the field): about the centre only.
    #[serde(default)]
    pub half_turn_pivots: Vec<f32>,
    /// With `half_turns`, an elongated held link is also turned about the six diagonals of two
    /// of its box axes, through each pivot (false, as a recorded configuration without the
    /// field ran: the three axes).
    #[serde(default)]
    pub diagonal_half_turns: bool,
    /// A link is elongated when its longest box side is at least this many times its second.
    #[serde(default)]
    pub elongated_aspect: f32,
    /// Pattern-search rounds (the polish's moves and first steps) every one of the best
    /// `probed_starts` swept starts gets before the cut to `refined_starts`, which then ranks
    /// them by their probed scores, when a link is elongated (`elongated_aspect`). 0 = off:
    /// the cut by the sweep's score, what a recorded configuration without the field ran.
    /// The survivors' polish goes on from where their probe stopped.
    #[serde(default)]
    pub probe_rounds: usize,
    /// Swept starts (best first) probed when `probe_rounds` > 0; fewer than `refined_starts` =
    /// `refined_starts`.
    #[serde(default)]
    pub probed_starts: usize,

    /// Halvings of the sweep's step around the best state.
    pub refine_rounds: usize,
    /// The swept starts (best first) that are refined and polished; the best after the polish
    /// is kept. The pose stage's estimate and its half turns often sweep within a point of each
    /// other, before the polish parts them. 0 (a recorded configuration without the field) = 1.
    #[serde(default)]
    pub refined_starts: usize,
    /// The polish's first state step, in the sweep's steps; 0 (a recorded configuration
    /// without the field) = the state refinement's last step. A state swept while the held
    /// part was still off can be many of those small steps from the truth.
    #[serde(default)]
    pub polish_state_step: f32,
    /// Rounds of sweeping the joints again from the polished pose; a round's states are
    /// refined and polished only when they already score better (0 = off, and what a recorded
    /// configuration without the field ran).
    #[serde(default)]
    pub resweeps: usize,
    /// Most rounds of the joint refinement, a pattern search: the anchor's six pose
    /// parameters (about and along its box axes, through its centre) and every state, each
    /// tried one step either way; the best move is kept while it improves the score, and the
    /// steps are halved when none does (0 = off).
    pub polish_rounds: usize,
    /// The joint refinement's first steps: translation (metres) and rotation (radians); a
    /// state's first step is set by `polish_state_step`.
    pub polish_translation_m: f32,
    pub polish_rotation_rad: f32,
    /// The refinement stops once its rotation step is below this (radians).
    pub polish_min_rotation_rad: f32,
    /// Crop side in pixels (square), around the whole object's bounding sphere.
    pub crop_px: u32,
    /// The crop's side over the bounding sphere's diameter.
    pub crop_scale: f32,
    /// Triangles per link for the search's renders (decimated when a link has more).
    pub link_triangles: usize,
    /// The anchor (free) link by name; `None`: the link the ROI's centre falls in.
    pub anchor: Option<String>,
    /// The pose stage renders the anchor link alone (true) or the whole reference model
    /// (false, the default), each in the ROI's sphere.
    pub pose_anchor_only: bool,
    /// The pose stage of an articulated object poses at most this many keypoint matches
    /// (`EstimatorConfig::keypoints` for rigid ones), and with more than one, each match's
    /// estimate goes through this search and the best composite score is kept. The pose
    /// stage's reference model shows every part at the reference state, so its scores fall
    /// below the acceptance score nearly always and cannot judge the matches: on the train
    /// split of `synth --articulated` (every 2nd image, 20 per object) judging up to 5 by the
    /// pose stage's score gave 9, 20 and 19 of 20 root-link successes against 11, 19 and 18
    /// with the first match only. With this search's 2026-12-25 defaults, root-link successes
    /// (hinged box, drawer, pliers) with 1 match, 3 judged by the pose stage and 3 judged by
    /// this search: seed 7's test split (every 3rd image, of 45) 27, 39, 36 / 29, 44, 39 /
    /// 32, 44, 41; seed 0's train split (of 40) 32, 39, 36 / 26, 40, 38 / 32, 40, 38.
    pub keypoint_matches: usize,
    /// The fine score's colour-edge weight for an articulated object (its pose stage and this
    /// search; `ScoreWeights::colour_edges` for rigid ones). The pose stage compares the
    /// reference model, every part at the reference state, whose moved parts' print borders
    /// lie where the capture has none. On the train split of `synth --articulated` (all 40
    /// images per object, rigid-box ROI, built-in perception; development data) the fine
    /// score's weight of 4 gave 26, 39 and 32 of 40 root-link successes (hinged box, drawer,
    /// pliers), 4 in the pose stage and 0 in this search 24, 39 and 34, 0 in both 27, 39, 36.
    pub colour_edges: f32,
    /// The fine score's chroma floor for an articulated object (`ScoreWeights::chroma_floor`,
    /// 0.05 for rigid ones). On the same train split, with the colour edges at 0: 0.1 gave
    /// 27, 39 and 36 of 40 root-link successes, 0.05 24, 39 and 33. A recorded configuration
    /// without the field ran with 0.1, and reads so (the struct's defaults fill it).
    pub chroma_floor: f32,
    /// The white balance's bound in this search (`ScoreWeights::white_balance_max_gain`; 1 =
    /// no white balance). The white balance is the median ratio of observed to model colour
    /// per channel; light added to every channel (ambient, highlights) raises a saturated
    /// part's small channels most, so a red lid filling most of the composite tints every
    /// render towards cyan up to the bound, and a yellow part beside it then disagrees in
    /// chroma with its own image (the unit test `a_saturated_part_lit_with_white_bends_...`:
    /// agreement 0 at a bound of 2, 1 without). The rigid pose stage keeps its bound of 2:
    /// there, without it, development seeds 11 and 12 (true mask, every pair) gave 472 of 576
    /// against 491. Here, on the two articulated development sets (rigid-box ROI, built-in
    /// perception): `synth --articulated --seed 7`'s test split, every 3rd image, 27, 39 and
    /// 29 of 45 root-link successes (hinged box, drawer, pliers) against 24, 39 and 28 at a
    /// bound of 2 (1.4: 25, 39, 28); seed 0's train split 30, 39 and 36 of 40 against 27, 39
    /// and 37 (1.4: 27, 39, 37). A recorded configuration without the field ran with 2, and
    /// reads so.
    #[serde(default = "recorded_white_balance_max_gain")]
    pub white_balance_max_gain: f32,
}

/// The joint search's white-balance bound before it was a field.
fn recorded_white_balance_max_gain() -> f32 {
    2.0
}

impl Default for JointSearchConfig {
    fn default() -> Self {
        JointSearchConfig {
            enabled: true,
            half_turns: true,
            // The pliers' failures on `synth --articulated --seed 7`'s test split (development
            // data) were turns of 157–180° about the grip, 24–40 mm (0.13–0.21 of the link's
            // 189 mm) from the box centre, some about tilted axes. With one keypoint match,
            // these starts, the probe and the sweep below (8 states, 5 halvings), root-link
            // successes (hinged box, drawer, pliers) went from 27, 39, 29 of 45 (seed 7's test
            // split, every 3rd image)
            // and 30, 39, 36 of 40 (seed 0's train split) to 27, 39, 36 and 32, 39, 36. Without
            // the probe the new starts gave 25, 39, 31 on seed 7 (the hinged box's links, not
            // elongated, turned about pivots too); the 8-state sweep alone 27, 39, 29.
            half_turn_pivots: vec![0.18],
            diagonal_half_turns: true,
            // The pliers' halves are 4.6 times as long as wide, the hinged box's and the
            // drawer unit's links at most 1.5.
            elongated_aspect: 2.0,
            probe_rounds: 3,
            probed_starts: 8,
            refine_rounds: 5,
            // On the train split of `synth --articulated` (all 40 images per object, every 2nd
            // and the others counted apart; development data), against one refined start, the
            // polish's state steps the refinement's last and no second sweep (23, 39 and 34 of
            // 40 root-link successes; hinged box, drawer, pliers): these three with 24 sweep
            // states gave 26, 39 and 35, with 16 states 27, 39 and 35 at 0.9× the time (12:
            // 25, 39, 35). Alone, the larger state step gave 24, 39, 34 and lowered the joint
            // medians; two refined starts with the second sweep 24, 39, 35.
            // (Then, with 4 halvings and before the starts above, 16; now 8 with 5 halvings,
            // the same final step: see `half_turn_pivots`.)
            sweep_states: 8,
            refined_starts: 3,
            polish_state_step: 1.0,
            resweeps: 1,
            // On the train split of `synth --articulated` (every 2nd image, 20 per object,
            // development data): 3 rounds from 2 mm / 0.02 rad halved every round gave 11, 19
            // and 12 of 20 (hinged box, drawer, pliers); this pattern search 11, 19 and 18 (30
            // rounds stopping at 0.002 rad: 12, 19, 18 at 1.2× the joint search's time; 24 from
            // 0.2 rad / 10 mm: 11, 19, 17).
            polish_rounds: 16,
            polish_translation_m: 0.005,
            polish_rotation_rad: 0.1,
            // 0.005 rad before the three changes above; with them, on the same 120 train
            // images, 0.01 gave 27, 39 and 36 at 0.92× the evaluations (0.02: 26, 39, 36).
            polish_min_rotation_rad: 0.01,
            crop_px: 96,
            crop_scale: 1.1,
            link_triangles: 3000,
            anchor: None,
            pose_anchor_only: false,
            keypoint_matches: 3,
            colour_edges: 0.0,
            chroma_floor: 0.1,
            white_balance_max_gain: 1.0,
        }
    }
}

/// One object's links on one renderer, and the bounding sphere of the object over its range.
pub struct LinkMeshes {
    pub meshes: Vec<GpuMesh>,
    /// Each link's sparse viewpoint model, when the search draws candidates from points (a
    /// CPU rasteriser) instead of renders.
    pub points: Option<Vec<ViewModel>>,
    /// Centre (object frame, reference state) and radius of a sphere holding every link at
    /// every state with any one link held where the reference model has it.
    pub reach_centre: Vec3,
    pub reach_radius_m: f32,
}

impl LinkMeshes {
    /// Uploads each link (decimated to `cfg.link_triangles`) and measures the object's reach
    /// over states sampled across the limits, with each link in turn held. With `view_model`,
    /// each link also gets a viewpoint model at the density of the search's crop (two points
    /// per crop pixel at the reach's scale, as the pose stage's), from which the search then
    /// scores its candidates instead of rendering them.
    pub fn upload(
        renderer: &mut Renderer,
        model: &Articulated,
        q_ref: &[f32],
        cfg: &JointSearchConfig,
        view_model: Option<&ViewModelConfig>,
    ) -> Result<LinkMeshes, PoseError> {
        let mut meshes = Vec::with_capacity(model.links.len());
        for link in &model.links {
            let m = if link.mesh.triangles.len() > cfg.link_triangles {
                link.mesh.simplified(cfg.link_triangles)
            } else {
                link.mesh.clone()
            };
            meshes.push(renderer.upload(&m)?);
        }
        // Every link's vertices at the limits' corners (each joint at lower, middle and upper;
        // joints are few, so the sample is small).
        let movable = model.movable_joints();
        let mut points = Vec::new();
        let samples = 3usize.pow(movable.len().min(4) as u32);
        for s in 0..samples {
            let mut q: Vec<f32> = model.joints.iter().map(|j| j.lower).collect();
            let mut code = s;
            for &j in movable.iter().take(4) {
                let t = (code % 3) as f32 / 2.0;
                code /= 3;
                let joint = &model.joints[j];
                q[j] = joint.lower + t * (joint.upper - joint.lower);
            }
            // Each link in turn held where the reference model has it (the joint search
            // starts from every such hold), in the object frame at the reference state.
            let poses = model.object_from_links(&q);
            let reference = model.object_from_links(q_ref);
            for held in 0..model.links.len() {
                let object_from_moved = reference[held].compose(&poses[held].inverse());
                for (l, link) in model.links.iter().enumerate() {
                    let p = object_from_moved.compose(&poses[l]);
                    points.extend(
                        link.mesh
                            .positions
                            .iter()
                            .step_by(4)
                            .map(|v| p.transform_point(*v)),
                    );
                }
            }
        }
        let (lo, hi) = points.iter().fold(
            (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
            |(l, h), p| (l.min(*p), h.max(*p)),
        );
        let centre = (lo + hi) * 0.5;
        let radius = points
            .iter()
            .map(|p| p.distance(centre))
            .fold(0.0f32, f32::max);
        let points = view_model.map(|vm| {
            let spacing = ViewModel::spacing_for(2.0 * radius, cfg.crop_scale, cfg.crop_px, vm);
            model
                .links
                .iter()
                .map(|link| {
                    ViewModel::build(
                        &link.mesh,
                        link.mesh.bounds().center(),
                        spacing,
                        !crate::mesh::wound_outward(&link.mesh),
                        renderer.config(),
                        vm,
                    )
                })
                .collect()
        });
        Ok(LinkMeshes {
            meshes,
            points,
            reach_centre: centre,
            reach_radius_m: radius,
        })
    }
}

/// What the joint search found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointEstimate {
    /// The object (root link) frame's pose after the joint refinement.
    pub camera_from_object: Pose,
    /// Every joint's state (one entry per joint; fixed joints 0).
    pub q: Vec<f32>,
    /// Every link's pose in the camera frame.
    pub camera_from_links: Vec<Pose>,
    /// The composite's score at the sweep's start (the pose stage's anchor, reference states)
    /// and at the end.
    pub score_before: f32,
    pub score: f32,
    /// Render-and-score calls made, and the stage's wall time.
    pub evaluations: usize,
    pub time_ms: f64,
}

/// One candidate: the held link, its pose and the states.
#[derive(Debug, Clone)]
struct Candidate {
    held: usize,
    camera_from_held: Pose,
    q: Vec<f32>,
}

struct Search<'a> {
    model: &'a Articulated,
    meshes: &'a [GpuMesh],
    points: Option<&'a [ViewModel]>,
    crop: ObservedCrop,
    sphere: Sphere,
    weights: &'a ScoreWeights,
    evaluations: usize,
}

impl<'a> Search<'a> {
    /// The search's crop and sphere: the object's reach around where the pose stage's estimate
    /// (`camera_from_object_ref`, reference states) puts it.
    fn around(
        model: &'a Articulated,
        links: &'a LinkMeshes,
        obs: Observation<'_>,
        camera_from_object_ref: &Pose,
        weights: &'a ScoreWeights,
        cfg: &JointSearchConfig,
    ) -> Result<Search<'a>, PoseError> {
        let centre = camera_from_object_ref.transform_point(links.reach_centre);
        let diameter = 2.0 * links.reach_radius_m;
        let window = CropWindow::around(
            obs.intrinsics,
            centre,
            diameter,
            cfg.crop_scale,
            cfg.crop_px,
        )?;
        let crop = ObservedCrop::new(
            &window,
            obs.intrinsics,
            obs.rgb,
            obs.depth,
            None,
            &CropConfig::default(),
        )?;
        Ok(Search {
            model,
            crop,
            sphere: Sphere {
                centre,
                radius: links.reach_radius_m,
            },
            weights,
            evaluations: 0,
            meshes: &links.meshes,
            points: links.points.as_deref(),
        })
    }

    fn link_poses(&self, c: &Candidate) -> Vec<Pose> {
        let poses = self.model.object_from_links(&c.q);
        let camera_from_object = c.camera_from_held.compose(&poses[c.held].inverse());
        poses
            .iter()
            .map(|p| camera_from_object.compose(p))
            .collect()
    }

    /// Scores every candidate: from the links' viewpoint models together where there are
    /// any, else rendered (each link in one call), composited by depth and scored as renders.
    fn score(
        &mut self,
        renderer: &mut Renderer,
        cands: &[Candidate],
    ) -> Result<Vec<f32>, PoseError> {
        if cands.is_empty() {
            return Ok(Vec::new());
        }
        self.evaluations += cands.len();
        let poses: Vec<Vec<Pose>> = cands.iter().map(|c| self.link_poses(c)).collect();
        if let Some(vms) = self.points {
            // Each candidate's links drawn from their viewpoint models and scored together,
            // every visible point at one per crop pixel (no budget: the composite sees what
            // its renders would).
            return Ok(poses
                .par_iter()
                .map(|p| {
                    let parts: Vec<(&ViewModel, Pose)> =
                        vms.iter().zip(p.iter().copied()).collect();
                    score_points_composite(
                        &self.crop,
                        &parts,
                        &self.sphere,
                        usize::MAX,
                        self.weights,
                    )
                    .score
                })
                .collect());
        }
        let k = self.crop.window.intrinsics;
        let n = (k.width * k.height) as usize;
        let mut depth = vec![0.0f32; n * cands.len()];
        let mut colour = vec![[0u8; 4]; n * cands.len()];
        for (l, mesh) in self.meshes.iter().enumerate() {
            // Candidates that put this link in the same place share its tile: a sweep moves
            // only the links beyond the held one's joints.
            let mut unique: Vec<Pose> = Vec::new();
            let tile_of: Vec<usize> = poses
                .iter()
                .map(|p| match unique.iter().position(|u| same_place(u, &p[l])) {
                    Some(t) => t,
                    None => {
                        unique.push(p[l]);
                        unique.len() - 1
                    }
                })
                .collect();
            let views: Vec<View> = unique
                .iter()
                .map(|p| View {
                    camera_from_object: *p,
                    intrinsics: k,
                })
                .collect();
            let r = renderer.render(mesh, &views, RenderOptions::default())?;
            depth
                .par_chunks_mut(n)
                .zip(colour.par_chunks_mut(n))
                .zip(&tile_of)
                .for_each(|((d, c), &t)| {
                    let (rd, rc) = (r.depth_m(t), r.color(t));
                    for px in 0..n {
                        let z = rd[px];
                        if z > 0.0 && (d[px] <= 0.0 || z < d[px]) {
                            d[px] = z;
                            if !rc.is_empty() {
                                c[px] = rc[px];
                            }
                        }
                    }
                });
        }
        let renders = Renders::from_tiles(k.width, k.height, cands.len(), depth, colour);
        Ok((0..cands.len())
            .into_par_iter()
            .map(|i| score_view(&self.crop, &renders, i, &self.sphere, 0.0, self.weights).score)
            .collect())
    }

    /// The best of `cands` with its score, or `best` when none beats it.
    fn keep_best(
        &mut self,
        renderer: &mut Renderer,
        best: (Candidate, f32),
        cands: Vec<Candidate>,
    ) -> Result<(Candidate, f32), PoseError> {
        let scores = self.score(renderer, &cands)?;
        let mut best = best;
        for (c, s) in cands.into_iter().zip(scores) {
            if s > best.1 {
                best = (c, s);
            }
        }
        Ok(best)
    }
}

/// Whether two poses of a link are the same up to rounding (1e-6 in the rotation's entries,
/// 0.1 µm): the poses forward kinematics gives a held link at different states of other joints.
fn same_place(a: &Pose, b: &Pose) -> bool {
    a.translation.abs_diff_eq(b.translation, 1e-7) && a.rotation.abs_diff_eq(b.rotation, 1e-6)
}

/// The coarse sweep's step over `joint`'s limits.
fn sweep_step(joint: &Joint, cfg: &JointSearchConfig) -> f32 {
    (joint.upper - joint.lower) / (cfg.sweep_states.max(2) - 1) as f32
}

/// The composite's score of the object at `camera_from_object` with states `q`, in the crop
/// the joint search of the pose stage's estimate `camera_from_object_ref` scores in: the
/// truth's score beside the search's, to tell a search miss from the score's preference.
#[allow(clippy::too_many_arguments)]
pub fn score_at(
    renderer: &mut Renderer,
    model: &Articulated,
    links: &LinkMeshes,
    obs: Observation<'_>,
    camera_from_object_ref: &Pose,
    camera_from_object: &Pose,
    q: &[f32],
    weights: &ScoreWeights,
    cfg: &JointSearchConfig,
) -> Result<f32, PoseError> {
    let mut search = Search::around(model, links, obs, camera_from_object_ref, weights, cfg)?;
    let root = Candidate {
        held: model.root,
        camera_from_held: camera_from_object.compose(&model.object_from_links(q)[model.root]),
        q: q.to_vec(),
    };
    Ok(search.score(renderer, &[root])?[0])
}

/// Finds every movable joint's state and refines the free part's pose with them.
///
/// `camera_from_object_ref` is the pose stage's estimate, made with the model at state `q_ref`
/// (the reference state of `models/obj_XXXXXX.ply`). Which part that estimate got right is not
/// known: the anchor's ROI may have matched another part that covers it (a closed lid seen
/// from above). So the search starts from every link held where the estimate puts it, sweeps
/// the joints around it, and keeps the hold whose composite scores best.
#[allow(clippy::too_many_arguments)]
pub fn estimate_joints(
    renderer: &mut Renderer,
    model: &Articulated,
    links: &LinkMeshes,
    obs: Observation<'_>,
    camera_from_object_ref: &Pose,
    q_ref: &[f32],
    weights: &ScoreWeights,
    cfg: &JointSearchConfig,
) -> Result<JointEstimate, PoseError> {
    let t0 = Instant::now();
    let mut search = Search::around(model, links, obs, camera_from_object_ref, weights, cfg)?;
    let reference = model.object_from_links(q_ref);
    let mut holds = Vec::new();
    let mut any_elongated = false;
    for (held, object_from_held) in reference.iter().enumerate() {
        let pose = camera_from_object_ref.compose(object_from_held);
        holds.push(Candidate {
            held,
            camera_from_held: pose,
            q: q_ref.to_vec(),
        });
        if cfg.half_turns {
            let (turns, elongated) = half_turns(&model.links[held].mesh.bounds(), cfg);
            any_elongated |= elongated;
            for (pivot, axis) in turns {
                let c = pose.transform_point(pivot);
                let d = Mat3::from_axis_angle(pose.rotation * axis, std::f32::consts::PI);
                holds.push(Candidate {
                    held,
                    camera_from_held: Pose::new(d * pose.rotation, d * (pose.translation - c) + c),
                    q: q_ref.to_vec(),
                });
            }
        }
    }
    let score_before = search.score(renderer, &holds[..1])?[0];
    // Every start swept coarsely; the best few refined and polished.
    let mut swept = Vec::with_capacity(holds.len());
    for start in holds {
        swept.push(sweep_joints(&mut search, renderer, start, cfg)?);
    }
    swept.sort_by(|a, b| b.1.total_cmp(&a.1));
    let refined = cfg.refined_starts.max(1);
    // Each start to polish, with the steps and rounds its polish goes on with (none: from the
    // state refinement, every round).
    let mut starts: Vec<((Candidate, f32), Option<PolishSteps>)> =
        swept.into_iter().map(|s| (s, None)).collect();
    if cfg.probe_rounds > 0 && any_elongated {
        // A short polish of each of the best few ranks them instead of the sweep's score: a
        // start turned about the wrong pivot sweeps low until its pose has moved. The
        // survivors' polish goes on where the probe stopped.
        starts.truncate(cfg.probed_starts.max(refined));
        let mut probed = Vec::with_capacity(starts.len());
        for (start, _) in starts {
            let (found, steps) = refine_joints(&mut search, renderer, start, cfg)?;
            let (found, steps) =
                polish_joints(&mut search, renderer, found, steps, cfg.probe_rounds, cfg)?;
            probed.push((found, Some(steps)));
        }
        probed.sort_by(|a, b| b.0 .1.total_cmp(&a.0 .1));
        starts = probed;
    }
    starts.truncate(refined);
    let mut best: Option<(Candidate, f32)> = None;
    for (start, steps) in starts {
        let (found, steps, rounds) = match steps {
            Some(steps) => (
                start,
                steps,
                cfg.polish_rounds.saturating_sub(cfg.probe_rounds),
            ),
            None => {
                let (found, steps) = refine_joints(&mut search, renderer, start, cfg)?;
                (found, steps, cfg.polish_rounds)
            }
        };
        let (mut found, _) = polish_joints(&mut search, renderer, found, steps, rounds, cfg)?;
        for _ in 0..cfg.resweeps {
            // The polish runs again only where the new states already score better.
            let again = sweep_joints(&mut search, renderer, found.0.clone(), cfg)?;
            let (again, steps) = refine_joints(&mut search, renderer, again, cfg)?;
            if again.1 <= found.1 {
                break;
            }
            found = polish_joints(&mut search, renderer, again, steps, cfg.polish_rounds, cfg)?.0;
        }
        if best.as_ref().is_none_or(|b| found.1 > b.1) {
            best = Some(found);
        }
    }
    let Some(best) = best else {
        return Err(PoseError::NoObservedDepth { pixels: 0 });
    };
    let (c, score) = best;
    let camera_from_links = search.link_poses(&c);
    let camera_from_object = camera_from_links[model.root];
    Ok(JointEstimate {
        camera_from_object,
        q: c.q,
        camera_from_links,
        score_before,
        score,
        evaluations: search.evaluations,
        time_ms: t0.elapsed().as_secs_f64() * 1000.0,
    })
}

/// The half turns a held link's starts take (pivot and axis in the link's frame), and
/// whether the link is elongated (`cfg.elongated_aspect`): about each box axis through the
/// box centre; for an elongated link also through the pivots `cfg.half_turn_pivots` puts on
/// its longest axis, and with `cfg.diagonal_half_turns` about the diagonals of each two axes.
pub(crate) fn half_turns(bounds: &Bounds, cfg: &JointSearchConfig) -> (Vec<(Vec3, Vec3)>, bool) {
    let elongated = aspect(bounds) >= cfg.elongated_aspect;
    let centre = bounds.center();
    let long = long_axis(bounds);
    let mut pivots = vec![centre];
    let mut axes = vec![Vec3::X, Vec3::Y, Vec3::Z];
    if elongated {
        for &f in &cfg.half_turn_pivots {
            for sign in [-1.0f32, 1.0] {
                pivots.push(centre + long * (sign * f * bounds.size.dot(long)));
            }
        }
        if cfg.diagonal_half_turns {
            for (a, b) in [(Vec3::X, Vec3::Y), (Vec3::X, Vec3::Z), (Vec3::Y, Vec3::Z)] {
                axes.push((a + b).normalize());
                axes.push((a - b).normalize());
            }
        }
    }
    let turns = pivots
        .iter()
        .flat_map(|&p| axes.iter().map(move |&a| (p, a)))
        .collect();
    (turns, elongated)
}

/// The axis of a box's longest side.
fn long_axis(bounds: &Bounds) -> Vec3 {
    let s = bounds.size;
    if s.x >= s.y && s.x >= s.z {
        Vec3::X
    } else if s.y >= s.z {
        Vec3::Y
    } else {
        Vec3::Z
    }
}

/// A box's longest side over its second.
fn aspect(bounds: &Bounds) -> f32 {
    let mut s = bounds.size.to_array();
    s.sort_by(|a, b| b.total_cmp(a));
    s[0] / s[1].max(f32::MIN_POSITIVE)
}

/// The joint refinement's steps where it stands: translation (m), rotation (rad), and each
/// joint's state.
struct PolishSteps {
    translation: f32,
    rotation: f32,
    states: Vec<f32>,
}

impl PolishSteps {
    /// The first steps, the states' from the state refinement's last (`refined`) unless
    /// `cfg.polish_state_step` sets them.
    fn first(model: &Articulated, mut refined: Vec<f32>, cfg: &JointSearchConfig) -> PolishSteps {
        if cfg.polish_state_step > 0.0 {
            for j in model.movable_joints() {
                refined[j] = cfg.polish_state_step * sweep_step(&model.joints[j], cfg);
            }
        }
        PolishSteps {
            translation: cfg.polish_translation_m,
            rotation: cfg.polish_rotation_rad,
            states: refined,
        }
    }
}

/// The joint refinement: `rounds` of a pattern search over the held link's pose and every
/// state from `best`, from the steps `steps`; the best found and the steps it stopped at.
fn polish_joints(
    search: &mut Search<'_>,
    renderer: &mut Renderer,
    mut best: (Candidate, f32),
    steps: PolishSteps,
    rounds: usize,
    cfg: &JointSearchConfig,
) -> Result<((Candidate, f32), PolishSteps), PoseError> {
    let model = search.model;
    let PolishSteps {
        translation: mut ht,
        rotation: mut hr,
        states: mut steps,
    } = steps;
    // The held link stays the same through the refinement.
    let held_centre = model.links[best.0.held].mesh.bounds().center();
    for _ in 0..rounds {
        if hr < cfg.polish_min_rotation_rad {
            break;
        }
        let mut cands = Vec::new();
        let base = best.0.clone();
        let c_held = base.camera_from_held;
        // About and along the held part's own box axes, through its centre: a flat part's
        // roll about its long axis is one move, and a turn does not swing it across the image.
        let pivot = c_held.transform_point(held_centre);
        for axis in [Vec3::X, Vec3::Y, Vec3::Z] {
            let axis = c_held.rotation * axis;
            for sign in [-1.0f32, 1.0] {
                let mut c = base.clone();
                c.camera_from_held.translation += axis * (sign * ht);
                cands.push(c);
                let mut c = base.clone();
                let r = Mat3::from_axis_angle(axis, sign * hr);
                c.camera_from_held = Pose::new(
                    r * c_held.rotation,
                    r * (c_held.translation - pivot) + pivot,
                );
                cands.push(c);
            }
        }
        for j in model.movable_joints() {
            let joint = &model.joints[j];
            for sign in [-1.0f32, 1.0] {
                let mut c = base.clone();
                c.q[j] = (c.q[j] + sign * steps[j]).clamp(joint.lower, joint.upper);
                cands.push(c);
            }
        }
        let before = best.1;
        best = search.keep_best(renderer, best, cands)?;
        // A pattern search: the steps shrink only when no move improves the score.
        if best.1 <= before {
            ht *= 0.5;
            hr *= 0.5;
            for s in &mut steps {
                *s *= 0.5;
            }
        }
    }
    let steps = PolishSteps {
        translation: ht,
        rotation: hr,
        states: steps,
    };
    Ok((best, steps))
}

/// Every movable joint swept over its limits (root outwards) around `start`'s held link:
/// the best candidate and its score.
fn sweep_joints(
    search: &mut Search<'_>,
    renderer: &mut Renderer,
    start: Candidate,
    cfg: &JointSearchConfig,
) -> Result<(Candidate, f32), PoseError> {
    let model = search.model;
    let mut best = (start, f32::NEG_INFINITY);
    for j in model.movable_joints() {
        let joint = &model.joints[j];
        let n = cfg.sweep_states.max(2);
        let step = sweep_step(joint, cfg);
        let sweep: Vec<Candidate> = (0..n)
            .map(|i| {
                let mut c = best.0.clone();
                c.q[j] = joint.lower + step * i as f32;
                c
            })
            .collect();
        // The sweep replaces the state whatever it was: the start is a guess, not a result.
        let scores = search.score(renderer, &sweep)?;
        let (i, s) = scores
            .iter()
            .enumerate()
            .fold(
                (0, f32::NEG_INFINITY),
                |acc, (i, &s)| if s > acc.1 { (i, s) } else { acc },
            );
        best = (sweep[i].clone(), s);
    }
    Ok(best)
}

/// Each movable joint's state refined around `best` by halving steps from the sweep's; with
/// the joint refinement's first steps from there.
fn refine_joints(
    search: &mut Search<'_>,
    renderer: &mut Renderer,
    mut best: (Candidate, f32),
    cfg: &JointSearchConfig,
) -> Result<((Candidate, f32), PolishSteps), PoseError> {
    let model = search.model;
    let mut steps = vec![0.0f32; model.joints.len()];
    for j in model.movable_joints() {
        let joint = &model.joints[j];
        let mut h = sweep_step(joint, cfg);
        for _ in 0..cfg.refine_rounds {
            h *= 0.5;
            let cands = [-h, h]
                .iter()
                .map(|d| {
                    let mut c = best.0.clone();
                    c.q[j] = (c.q[j] + d).clamp(joint.lower, joint.upper);
                    c
                })
                .collect();
            best = search.keep_best(renderer, best, cands)?;
        }
        steps[j] = h;
    }
    Ok((best, PolishSteps::first(model, steps, cfg)))
}

/// The anchor link: the one `cfg.anchor` names, else the one the ROI's centre falls in
/// ([`Articulated::anchor_link`]).
pub fn anchor_link(
    model: &Articulated,
    q_ref: &[f32],
    roi_centre_object: Vec3,
    cfg: &JointSearchConfig,
) -> Result<usize, ArticulatedError> {
    model.anchor_link(q_ref, roi_centre_object, cfg.anchor.as_deref())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn turned_about(pivot: Vec3, axis: Vec3, p: Vec3) -> Vec3 {
        let d = Mat3::from_axis_angle(axis, std::f32::consts::PI);
        d * (p - pivot) + pivot
    }

    #[test]
    fn an_elongated_link_is_also_turned_about_its_grips_and_a_compact_one_about_its_centre() {
        let cfg = JointSearchConfig::default();
        // A pliers' half: 189 × 41 × 14 mm, its box from the origin.
        let half = Bounds {
            min: Vec3::ZERO,
            size: Vec3::new(0.189, 0.041, 0.014),
        };
        let (turns, elongated) = half_turns(&half, &cfg);
        assert!(elongated);
        // Centre and two pivots, each with the 3 box axes and the 6 diagonals.
        assert_eq!(turns.len(), 27);
        let centre = half.center();
        let mut offsets: Vec<f32> = turns.iter().map(|(p, _)| p.x - centre.x).collect();
        offsets.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
        let expect = [0.0, -0.18 * 0.189, 0.18 * 0.189];
        assert_eq!(offsets.len(), 3, "{offsets:?}");
        for (o, e) in offsets.iter().zip(expect) {
            assert!(
                (o - e).abs() < 1e-6,
                "pivot {o} m from the centre, expected {e}"
            );
        }
        for (p, a) in &turns {
            assert!((p.y - centre.y).abs() < 1e-7 && (p.z - centre.z).abs() < 1e-7);
            assert!((a.length() - 1.0).abs() < 1e-6);
        }
        // A turn about the grip 34 mm from the centre, about the normal, moves the centre
        // 68 mm: out of reach of the polish's 5 mm steps.
        let grip = centre - Vec3::X * 0.18 * 0.189;
        assert!(turns.contains(&(grip, Vec3::Z)));
        let moved = (turned_about(grip, Vec3::Z, centre) - centre).length();
        assert!((moved - 0.068).abs() < 1e-3, "{moved}");

        // The hinged box's base, 120 × 80 × 40 mm: the three half turns about its centre.
        let base = Bounds {
            min: Vec3::ZERO,
            size: Vec3::new(0.12, 0.08, 0.04),
        };
        let (turns, elongated) = half_turns(&base, &cfg);
        assert!(!elongated);
        let c = base.center();
        assert_eq!(turns, vec![(c, Vec3::X), (c, Vec3::Y), (c, Vec3::Z)]);

        // A recorded configuration without the new fields reads them off: every link is
        // turned about its centre only, as it ran.
        let recorded: JointSearchConfig = serde_json::from_str(r#"{"sweep_states": 16}"#).unwrap();
        assert!(recorded.half_turn_pivots.is_empty() && !recorded.diagonal_half_turns);
        assert_eq!(recorded.probe_rounds, 0);
        assert_eq!(half_turns(&half, &recorded).0.len(), 3);
    }
}
