//! The classical refiner: projective point-to-plane ICP on depth restricted to the ROI sphere,
//! then a score-driven local search over rotations with shrinking steps.
//!
//! ICP fixes translation and the tilt of a part but leaves a cap's rotation about its axis where
//! the hypothesis put it (30 % success in the first design's measurement); the render-and-compare search, which sees
//! colour, settles that (67–100 %). Every iteration renders all hypotheses being refined in one
//! call. The normal equations are a 6×6 solve, written out. The polish may instead use argmin's
//! Nelder–Mead (`polish_solver`), one score at a time: on the development seeds it found 76 of
//! 96 poses against the search's 79, at 3 % less time (docs/design.md), so the search stays
//! the default.

use super::crop::{normals_of, ObservedCrop};
use super::score::{
    score_points, score_view, score_view_sampled, score_view_shifted, visible_points,
    ScoreBreakdown, ScoreWeights, Sphere,
};
use super::viewmodel::ViewModel;
use super::PoseError;
use crate::geometry::Pose;
use crate::render::{GpuMesh, RenderOptions, Renderer, Renders, View};
use glam::{DVec3, Mat3, Vec2, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Every tunable of the refiner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RefineConfig {
    /// Render–associate–solve iterations (PartPose/FoundationPose: 5).
    pub icp_iterations: usize,
    /// Gauss–Newton steps per render, re-associating by projection into the observation.
    pub gauss_newton_steps: usize,
    /// Correspondences farther apart than this are rejected; the gate shrinks linearly from
    /// the first to the last iteration (metres).
    pub assoc_start_m: f32,
    pub assoc_end_m: f32,
    /// Normals must agree to this cosine (rejects the table under an edge).
    pub normal_min_cos: f32,
    /// Huber threshold on the point-to-plane residual (metres).
    pub huber_m: f32,
    /// Fewer correspondences than this leave the pose unchanged.
    pub min_correspondences: usize,
    /// Largest rotation and translation of one step (damping against wild steps).
    pub max_step_rad: f32,
    pub max_step_m: f32,
    /// Rounds of the rotation search (each: one render of 6 candidates per hypothesis).
    pub search_rounds: usize,
    pub search_step_rad: f32,
    /// Translation step across the image (camera x and y), in ROI diameters, shrinking with
    /// the rotation step: point-to-plane ICP leaves a box's slide along its faces free, and the
    /// score (silhouette, free space, colour) sees it.
    pub search_step_diameters: f32,
    /// Moves along the probes' finite-difference gradient tried per round, at 1, 2, …
    /// steps (0 = axis probes only).
    pub search_gradient_steps: usize,
    /// The step is multiplied by this when no candidate improves the score.
    pub search_shrink: f32,
    /// Only this many best hypotheses enter the search. Point-to-plane ICP cannot turn a flat
    /// part about its normal, so a coarse hypothesis 0.3 rad off in that turn ranks below
    /// mirror images after ICP, though the search climbs from it to the truth: the default
    /// searches every kept hypothesis.
    pub search_hypotheses: usize,
    /// ICP iterations after the search (translation follows the new rotation).
    pub final_icp_iterations: usize,
    /// After the first ICP, the best this-many hypotheses are also tried turned by each of the
    /// 23 other rotations that map the model's bounding box onto itself (quarter and half
    /// turns about its axes, through the ROI centre), ICP'd, aligned laterally and scored:
    /// box-like, flat and cylindrical parts look alike in depth under those turns, and they
    /// are too far for the search's small steps to reach.
    pub flip_hypotheses: usize,
    /// The best this-many turned hypotheses join the search.
    pub flip_keep: usize,
    /// Before the rescoring, the best this-many distinct candidates (one per rotation basin)
    /// are each given ICP and a fresh, longer search: the winner's basin has had the most
    /// refinement, and a turned alternative would otherwise lose on polish, not on fit.
    pub polish_keep: usize,
    /// Rounds of that search (its step starts at half of `search_step_rad`).
    pub polish_rounds: usize,
    /// What polishes: the score-driven search, or argmin's Nelder–Mead over the six pose
    /// parameters (same starting steps, 10 iterations per search round).
    pub polish_solver: PolishSolver,
    /// ICP iterations given to each flipped hypothesis.
    pub flip_icp_iterations: usize,
    /// The final choice also rescores the winner's three half turns about its box axes
    /// through the ROI centre, at full detail: a part turned end to end in place that the
    /// inner loop's cheaper score let through. A recorded configuration without the field
    /// did not, and reads so.
    #[serde(default)]
    pub final_half_turns: bool,
    /// Rounds of the polish's search given to each aligned half turn before it is rescored
    /// (its step starts at half of `search_step_rad`). A half turn about an axis a little off
    /// the one the truth is turned about lands ~2× that tilt away, which the alignment's 5 ICP
    /// iterations do not always close. 0 = alignment only, what a recorded configuration
    /// without the field ran.
    #[serde(default)]
    pub final_half_turn_rounds: usize,
    /// The search stops once every step is below this (radians).
    pub search_min_step_rad: f32,
    /// Model points one ICP step of the viewpoint model takes (a random subset of the visible
    /// points, at most one per crop pixel). 1000 normal equations' rows fix six parameters
    /// many times over; on the development seeds (every 3rd test pair of variant seeds 11 and
    /// 12, 192 pairs, 500 points per score) 1000 scored 154, 500 149, all (up to ~9000) 150
    /// at 1000 points per score.
    pub icp_points: usize,
    /// Lateral alignment after ICP: 3×3 grids of render shifts (pixels of the fine crop), each
    /// around the previous best. Point-to-plane ICP cannot slide a flat face (a tag, a box
    /// side) across itself; the score's silhouette and colour terms see that slide, and a
    /// shifted score needs no new render.
    pub align_shift_px: Vec<i32>,
    /// The shift search scores every this-many-th pixel in x and y; the chosen shift is then
    /// scored in full.
    pub align_stride: usize,
    /// The settle: after the final choice, up to this many distinct candidates whose
    /// full-detail scores lie within the points' sampling error of the best's are searched
    /// again from every visible point (one per crop pixel, no budget) and rescored at full
    /// detail (the viewpoint model's inner loop only; fewer than 2: none). A recorded
    /// configuration without the field ran without it.
    #[serde(default)]
    pub settle_basins: usize,
    /// The settle's search: its rounds, first rotation step and the step it stops below.
    #[serde(default)]
    pub settle_rounds: usize,
    #[serde(default)]
    pub settle_step_rad: f32,
    #[serde(default)]
    pub settle_min_step_rad: f32,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            icp_iterations: 5,
            gauss_newton_steps: 2,
            assoc_start_m: 0.02,
            assoc_end_m: 0.006,
            normal_min_cos: 0.5,
            huber_m: 0.003,
            min_correspondences: 30,
            max_step_rad: 0.25,
            max_step_m: 0.02,
            search_rounds: 6,
            search_step_rad: 0.2,
            search_step_diameters: 0.08,
            search_shrink: 0.5,
            search_gradient_steps: 2,
            search_hypotheses: 8,
            final_icp_iterations: 1,
            flip_hypotheses: 2,
            flip_keep: 3,
            polish_keep: 3,
            polish_rounds: 10,
            polish_solver: PolishSolver::default(),
            flip_icp_iterations: 5,
            final_half_turns: true,
            final_half_turn_rounds: 10,
            search_min_step_rad: 0.02,
            icp_points: 1000,
            align_shift_px: vec![16, 8, 4, 2, 1],
            align_stride: 2,
            settle_basins: 2,
            settle_rounds: 8,
            settle_step_rad: 0.1,
            settle_min_step_rad: 0.01,
        }
    }
}

impl RefineConfig {
    /// The search's translation step for a rotation step of `step_rad` in a ROI sphere of
    /// `radius_m`: `search_step_diameters` of its diameter at the first step, shrinking with it.
    fn translation_step_m(&self, radius_m: f32, step_rad: f32) -> f32 {
        self.search_step_diameters * 2.0 * radius_m * step_rad / self.search_step_rad.max(1e-6)
    }
}

/// The polish's optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolishSolver {
    #[default]
    Search,
    NelderMead,
}

/// The pose `x` = (rotation vector about `c`, translation; radians and metres) away from `pose`.
fn moved_by(pose: &Pose, c: Vec3, x: &[f64]) -> Pose {
    let r = Vec3::new(x[0] as f32, x[1] as f32, x[2] as f32);
    let mut p = rotate_about(pose, c, exp_so3(r));
    p.translation += Vec3::new(x[3] as f32, x[4] as f32, x[5] as f32);
    p
}

struct NegativeScore<'a, 'b> {
    renderer: std::cell::RefCell<&'a mut Renderer>,
    ctx: &'a RefineContext<'b>,
    start: Pose,
    centre: Vec3,
}

impl argmin::core::CostFunction for NegativeScore<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let pose = moved_by(&self.start, self.centre, x);
        let s = self
            .ctx
            .score_all(&mut self.renderer.borrow_mut(), &[pose])?;
        Ok(-(s[0].score as f64))
    }
}

/// The polish by Nelder–Mead (argmin): from each hypothesis, a simplex of its rotation step
/// about the camera axes through the ROI centre and the search's matching translation steps,
/// `cfg.search_rounds` × 10 iterations at most. Keeps a result only when it scores higher.
pub fn nelder_mead(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    hyps: &mut [Hypothesis],
    cfg: &RefineConfig,
) -> Result<(), PoseError> {
    use argmin::core::{Executor, State};
    for h in hyps.iter_mut() {
        let centre = h.pose.transform_point(ctx.roi_centre_model);
        let step_m = cfg.translation_step_m(ctx.radius_m, h.step_rad);
        let steps = [h.step_rad, h.step_rad, h.step_rad, step_m, step_m, step_m];
        let mut simplex = vec![vec![0.0f64; 6]];
        for (i, s) in steps.iter().enumerate() {
            let mut v = vec![0.0f64; 6];
            v[i] = *s as f64;
            simplex.push(v);
        }
        let cost = NegativeScore {
            renderer: std::cell::RefCell::new(&mut *renderer),
            ctx,
            start: h.pose,
            centre,
        };
        let solver = argmin::solver::neldermead::NelderMead::new(simplex)
            .with_sd_tolerance(1e-3)
            .map_err(|e| PoseError::Solver(e.to_string()))?;
        let res = Executor::new(cost, solver)
            .configure(|st| st.max_iters((cfg.search_rounds * 10) as u64))
            .run()
            .map_err(|e| PoseError::Solver(e.to_string()))?;
        let state = res.state();
        if let Some(x) = state.get_best_param() {
            if -state.get_best_cost() > h.score.score as f64 {
                let pose = moved_by(&h.pose, centre, x);
                h.score = ctx.score_all(renderer, &[pose])?[0];
                h.pose = pose;
            }
        }
    }
    Ok(())
}

/// One hypothesis being refined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hypothesis {
    pub pose: Pose,
    pub score: ScoreBreakdown,
    /// Current step of the rotation search (radians).
    pub step_rad: f32,
}

/// What hypotheses are drawn from: a mesh on the GPU renderer, or the sparse viewpoint
/// model's points splatted on the CPU. Both give [`Renders`] of the same layout.
#[derive(Clone, Copy)]
pub enum Surface<'a> {
    Mesh(&'a GpuMesh),
    Points(&'a ViewModel),
}

impl Surface<'_> {
    pub fn draw(
        &self,
        renderer: &mut Renderer,
        views: &[View],
        opts: RenderOptions,
    ) -> Result<Renders, PoseError> {
        Ok(match self {
            Surface::Mesh(mesh) => renderer.render(mesh, views, opts)?,
            Surface::Points(points) => points.render(views, opts.color),
        })
    }
}

/// What the refiner needs besides the hypotheses: the crop and the ROI.
pub struct RefineContext<'a> {
    pub obs: &'a ObservedCrop,
    pub surface: Surface<'a>,
    /// ROI centre (model frame) and the compared sphere's radius (metres).
    pub roi_centre_model: Vec3,
    pub radius_m: f32,
    pub weights: &'a ScoreWeights,
    /// Score points from every visible point (one per crop pixel) instead of the viewpoint
    /// model's budget.
    pub every_point: bool,
}

impl RefineContext<'_> {
    /// The point budget of a score sampled at every `stride`-th pixel.
    fn budget(&self, vm: &ViewModel, stride: usize) -> usize {
        if self.every_point {
            usize::MAX
        } else {
            vm.budget(stride)
        }
    }

    pub fn sphere(&self, pose: &Pose) -> Sphere {
        Sphere {
            centre: pose.transform_point(self.roi_centre_model),
            radius: self.radius_m,
        }
    }

    fn views(&self, poses: &[Pose]) -> Vec<View> {
        poses
            .iter()
            .map(|p| View {
                camera_from_object: *p,
                intrinsics: self.obs.window.intrinsics,
            })
            .collect()
    }

    /// Renders and scores the poses in one call.
    pub fn score_all(
        &self,
        renderer: &mut Renderer,
        poses: &[Pose],
    ) -> Result<Vec<ScoreBreakdown>, PoseError> {
        if let Surface::Points(vm) = self.surface {
            return Ok(poses
                .par_iter()
                .map(|p| {
                    score_points(
                        self.obs,
                        vm,
                        p,
                        &self.sphere(p),
                        self.budget(vm, 1),
                        self.weights,
                    )
                })
                .collect());
        }
        let renders = self
            .surface
            .draw(renderer, &self.views(poses), RenderOptions::default())?;
        Ok((0..poses.len())
            .into_par_iter()
            .map(|i| {
                score_view(
                    self.obs,
                    &renders,
                    i,
                    &self.sphere(&poses[i]),
                    0.0,
                    self.weights,
                )
            })
            .collect())
    }
}

/// Renders the hypotheses once (with colour) and moves each across the image by the render
/// shift that scores best (grids of `steps_px`, coarse to fine); sets their scores.
pub fn align_laterally(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    hyps: &mut [Hypothesis],
    steps_px: &[i32],
    stride: usize,
) -> Result<(), PoseError> {
    let k = ctx.obs.window.intrinsics;
    if let Surface::Points(vm) = ctx.surface {
        hyps.par_iter_mut().for_each(|h| {
            let z = ctx.sphere(&h.pose).centre.z.max(1e-3);
            let start = h.pose;
            let moved = |s: [i32; 2]| {
                let mut p = start;
                p.translation += Vec3::new(s[0] as f32 * z / k.fx, s[1] as f32 * z / k.fy, 0.0);
                p
            };
            let score_at = |s: [i32; 2], stride: usize| {
                let p = moved(s);
                score_points(
                    ctx.obs,
                    vm,
                    &p,
                    &ctx.sphere(&p),
                    ctx.budget(vm, stride),
                    ctx.weights,
                )
            };
            let best = best_shift(steps_px, |s| score_at(s, stride));
            h.pose = moved(best.0);
            h.score = score_points(
                ctx.obs,
                vm,
                &h.pose,
                &ctx.sphere(&h.pose),
                ctx.budget(vm, 1),
                ctx.weights,
            );
        });
        return Ok(());
    }
    let poses: Vec<Pose> = hyps.iter().map(|h| h.pose).collect();
    let renders = ctx
        .surface
        .draw(renderer, &ctx.views(&poses), RenderOptions::default())?;
    hyps.par_iter_mut().enumerate().for_each(|(i, h)| {
        let sphere = ctx.sphere(&h.pose);
        let z = sphere.centre.z.max(1e-3);
        let delta = |s: [i32; 2]| Vec3::new(s[0] as f32 * z / k.fx, s[1] as f32 * z / k.fy, 0.0);
        let moved = |s: [i32; 2]| Sphere {
            centre: sphere.centre + delta(s),
            radius: sphere.radius,
        };
        let score_at = |s: [i32; 2]| {
            score_view_sampled(ctx.obs, &renders, i, &moved(s), 0.0, s, stride, ctx.weights)
        };
        let best = best_shift(steps_px, score_at);
        h.pose.translation += delta(best.0);
        h.score = score_view_shifted(
            ctx.obs,
            &renders,
            i,
            &moved(best.0),
            0.0,
            best.0,
            ctx.weights,
        );
    });
    Ok(())
}

/// The shift (pixels) that scores best over 3 × 3 grids of `steps_px`, each around the previous
/// best, starting from no shift; and its score.
fn best_shift(
    steps_px: &[i32],
    score_at: impl Fn([i32; 2]) -> ScoreBreakdown,
) -> ([i32; 2], ScoreBreakdown) {
    let mut best = ([0i32, 0i32], score_at([0, 0]));
    for &step in steps_px.iter().filter(|s| **s > 0) {
        let centre = best.0;
        for dy in -1..=1 {
            for dx in -1..=1 {
                if dx == 0 && dy == 0 {
                    continue;
                }
                let s = [centre[0] + dx * step, centre[1] + dy * step];
                let sc = score_at(s);
                if sc.score > best.1.score {
                    best = (s, sc);
                }
            }
        }
    }
    best
}

/// `n` ICP iterations for all hypotheses (one depth render per iteration).
pub fn icp(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    hyps: &mut [Hypothesis],
    iterations: usize,
    cfg: &RefineConfig,
) -> Result<(), PoseError> {
    for it in 0..iterations {
        let frac = if iterations > 1 {
            it as f32 / (iterations - 1) as f32
        } else {
            1.0
        };
        let gate = cfg.assoc_start_m + (cfg.assoc_end_m - cfg.assoc_start_m) * frac;
        match ctx.surface {
            Surface::Points(vm) => hyps.par_iter_mut().for_each(|h| {
                let sphere = ctx.sphere(&h.pose);
                let surface = visible_points(ctx.obs, vm, &h.pose, &sphere, cfg.icp_points);
                h.pose = icp_one(ctx, &surface, h.pose, gate, cfg);
            }),
            Surface::Mesh(_) => {
                let poses: Vec<Pose> = hyps.iter().map(|h| h.pose).collect();
                let renders =
                    ctx.surface
                        .draw(renderer, &ctx.views(&poses), RenderOptions::depth_only())?;
                hyps.par_iter_mut().enumerate().for_each(|(i, h)| {
                    let surface = visible_surface(ctx, &renders, i, &h.pose);
                    h.pose = icp_one(ctx, &surface, h.pose, gate, cfg);
                });
            }
        }
    }
    Ok(())
}

/// Model points and normals of the visible surface of view `i` inside the ROI sphere.
fn visible_surface(
    ctx: &RefineContext<'_>,
    renders: &Renders,
    i: usize,
    pose: &Pose,
) -> Vec<(Vec3, Vec3)> {
    let k = &ctx.obs.window.intrinsics;
    let n = k.width as usize;
    let rd = renders.depth_m(i);
    let points: Vec<Vec3> = rd
        .iter()
        .enumerate()
        .map(|(j, &z)| {
            if z > 0.0 {
                k.unproject(Vec2::new((j % n) as f32, (j / n) as f32), z)
            } else {
                Vec3::ZERO
            }
        })
        .collect();
    let normals = normals_of(&points, rd, n, 1, 0.01);
    let sphere = ctx.sphere(pose);
    let inv = pose.inverse();
    points
        .iter()
        .zip(&normals)
        .filter(|(q, nrm)| nrm.length_squared() > 0.0 && sphere.contains(**q))
        .map(|(q, nrm)| (inv.transform_point(*q), inv.transform_vector(*nrm)))
        .collect()
}

fn icp_one(
    ctx: &RefineContext<'_>,
    surface: &[(Vec3, Vec3)],
    start: Pose,
    gate: f32,
    cfg: &RefineConfig,
) -> Pose {
    let obs = ctx.obs;
    let k = &obs.window.intrinsics;
    let n = k.width as i64;
    let mut pose = start;
    for _ in 0..cfg.gauss_newton_steps {
        let c = pose.transform_point(ctx.roi_centre_model);
        let mut h = [[0.0f64; 6]; 6];
        let mut b = [0.0f64; 6];
        let mut count = 0usize;
        for (x, nx) in surface {
            let q = pose.transform_point(*x);
            let nq = pose.transform_vector(*nx);
            let Some(uv) = k.project(q) else { continue };
            let (u, v) = (
                crate::geometry::nearest_pixel(uv.x),
                crate::geometry::nearest_pixel(uv.y),
            );
            if u < 0 || v < 0 || u >= n || v >= n {
                continue;
            }
            let j = (v * n + u) as usize;
            let ns = obs.normals[j];
            if obs.depth_m[j] <= 0.0 || ns.length_squared() == 0.0 {
                continue;
            }
            let s = obs.points[j];
            if q.distance(s) > gate || nq.dot(ns) < cfg.normal_min_cos {
                continue;
            }
            let r = ns.dot(q - s) as f64;
            let w = if r.abs() < cfg.huber_m as f64 {
                1.0
            } else {
                cfg.huber_m as f64 / r.abs()
            };
            let a = (q - c).cross(ns);
            let jrow = [
                a.x as f64,
                a.y as f64,
                a.z as f64,
                ns.x as f64,
                ns.y as f64,
                ns.z as f64,
            ];
            // The upper triangle only (the matrix is symmetric; mirrored below).
            for p in 0..6 {
                let wp = w * jrow[p];
                for q2 in p..6 {
                    h[p][q2] += wp * jrow[q2];
                }
                b[p] -= wp * r;
            }
            count += 1;
        }
        #[allow(clippy::needless_range_loop)]
        for p in 0..6 {
            for q2 in 0..p {
                h[p][q2] = h[q2][p];
            }
        }
        if count < cfg.min_correspondences {
            break;
        }
        // Levenberg-style damping keeps unobservable directions (a cap's axis) still.
        let trace: f64 = (0..6).map(|d| h[d][d]).sum();
        for (d, row) in h.iter_mut().enumerate() {
            row[d] += 1e-6 * trace / 6.0 + 1e-12;
        }
        let Some(x) = solve6(h, b) else { break };
        let mut omega = DVec3::new(x[0], x[1], x[2]).as_vec3();
        let mut dt = DVec3::new(x[3], x[4], x[5]).as_vec3();
        if omega.length() > cfg.max_step_rad {
            omega *= cfg.max_step_rad / omega.length();
        }
        if dt.length() > cfg.max_step_m {
            dt *= cfg.max_step_m / dt.length();
        }
        pose = rotate_about(&pose, c, exp_so3(omega));
        pose.translation += dt;
    }
    pose
}

/// The pose moved by rotation `d` about the camera-frame point `c`.
pub fn rotate_about(pose: &Pose, c: Vec3, d: Mat3) -> Pose {
    Pose::new(d * pose.rotation, d * (pose.translation - c) + c)
}

fn exp_so3(omega: Vec3) -> Mat3 {
    let angle = omega.length();
    if angle < 1e-12 {
        Mat3::IDENTITY
    } else {
        Mat3::from_axis_angle(omega / angle, angle)
    }
}

/// Gaussian elimination with partial pivoting; `None` for a singular system.
// Rows `row` and `col` of `a` are read and written together: indices are clearer than zips.
#[allow(clippy::needless_range_loop)]
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    for col in 0..6 {
        let pivot = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-18 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in (col + 1)..6 {
            let f = a[row][col] / a[col][col];
            for k in col..6 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for row in (0..6).rev() {
        let mut s = b[row];
        for k in (row + 1)..6 {
            s -= a[row][k] * x[k];
        }
        x[row] = s / a[row][row];
    }
    Some(x)
}

/// The 3 of the 23 turns of [`box_turns`] that are half turns about one box axis: the pose
/// turned by π about its model x, y or z axis through the ROI centre.
pub fn half_turns(pose: &Pose, roi_centre_model: Vec3) -> [Pose; 3] {
    let c = pose.transform_point(roi_centre_model);
    let r = pose.rotation;
    [
        Vec3::new(1.0, -1.0, -1.0),
        Vec3::new(-1.0, 1.0, -1.0),
        Vec3::new(-1.0, -1.0, 1.0),
    ]
    .map(|d| rotate_about(pose, c, r * Mat3::from_diagonal(d) * r.transpose()))
}

/// The pose turned by each of the 23 non-identity rotations of the cube group (signed
/// permutations with determinant +1) about the model's axes through the ROI centre.
pub fn box_turns(pose: &Pose, roi_centre_model: Vec3) -> Vec<Pose> {
    let c = pose.transform_point(roi_centre_model);
    let mut out = Vec::with_capacity(23);
    let perms = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    for perm in perms {
        for signs in 0..8u32 {
            let mut cols = [Vec3::ZERO; 3];
            for (col, &axis) in perm.iter().enumerate() {
                let sign = if signs & (1 << col) != 0 { -1.0 } else { 1.0 };
                cols[col] = Vec3::AXES[axis] * sign;
            }
            let turn = Mat3::from_cols(cols[0], cols[1], cols[2]);
            if (turn.determinant() - 1.0).abs() > 1e-3 || turn == Mat3::IDENTITY {
                continue;
            }
            let d = pose.rotation * turn * pose.rotation.transpose();
            out.push(rotate_about(pose, c, d));
        }
    }
    out
}

/// The score-driven rotation search: each round renders, for every hypothesis, ±step about the
/// camera's three axes through the ROI centre, keeps the best if it beats the current score and
/// otherwise shrinks that hypothesis's step. `hyps[..].score` must be current on entry.
pub fn local_search(
    renderer: &mut Renderer,
    ctx: &RefineContext<'_>,
    hyps: &mut [Hypothesis],
    cfg: &RefineConfig,
) -> Result<(), PoseError> {
    for _ in 0..cfg.search_rounds {
        if hyps.iter().all(|h| h.step_rad < cfg.search_min_step_rad) {
            break;
        }
        // ± rotation about each camera axis, ± translation along each: depth alone does not
        // settle a flat part's distance when the ICP that would was given to another basin.
        let per = 12;
        let step_m = |h: &Hypothesis| cfg.translation_step_m(ctx.radius_m, h.step_rad);
        let mut poses = Vec::with_capacity(hyps.len() * per);
        for h in hyps.iter() {
            let c = h.pose.transform_point(ctx.roi_centre_model);
            let step_m = step_m(h);
            for axis in [Vec3::X, Vec3::Y, Vec3::Z] {
                for sign in [1.0f32, -1.0] {
                    let d = Mat3::from_axis_angle(axis, sign * h.step_rad);
                    poses.push(rotate_about(&h.pose, c, d));
                }
            }
            for axis in [Vec3::X, Vec3::Y, Vec3::Z] {
                for sign in [1.0f32, -1.0] {
                    let mut p = h.pose;
                    p.translation += axis * sign * step_m;
                    poses.push(p);
                }
            }
        }
        let scores = ctx.score_all(renderer, &poses)?;
        // The axis probes are also a finite-difference gradient. A score whose ridge runs
        // diagonally in pose space (turn and slide together, as a flat part's print asks)
        // rises along the gradient where no single probe does.
        let mut grad_poses = Vec::new();
        for (hi, h) in hyps.iter().enumerate() {
            let probe: [f32; 12] = std::array::from_fn(|k| scores[hi * per + k].score);
            grad_poses.extend(gradient_moves(
                &h.pose,
                h.pose.transform_point(ctx.roi_centre_model),
                &probe,
                h.step_rad,
                step_m(h),
                cfg.search_gradient_steps,
            ));
        }
        let grad_scores = if grad_poses.is_empty() {
            Vec::new()
        } else {
            ctx.score_all(renderer, &grad_poses)?
        };
        let gper = cfg.search_gradient_steps;
        for (hi, h) in hyps.iter_mut().enumerate() {
            let probes = (0..per).map(|c| (&poses[hi * per + c], &scores[hi * per + c]));
            let along =
                (0..gper).map(|c| (&grad_poses[hi * gper + c], &grad_scores[hi * gper + c]));
            let best = probes
                .chain(along)
                .max_by(|a, b| a.1.score.total_cmp(&b.1.score));
            match best {
                Some((pose, score)) if score.score > h.score.score => {
                    h.pose = *pose;
                    h.score = *score;
                }
                _ => h.step_rad *= cfg.search_shrink,
            }
        }
    }
    Ok(())
}

/// Poses 1, 2, … `steps` steps along the finite-difference gradient of the 12 axis probes
/// (± rotation about camera x, y, z through `c`, then ± translation along them, in that
/// order), the gradient measured in step units: a rotation step is `step_rad`, a translation
/// step `step_m`. A flat gradient gives the pose itself.
pub fn gradient_moves(
    pose: &Pose,
    c: Vec3,
    probe: &[f32; 12],
    step_rad: f32,
    step_m: f32,
    steps: usize,
) -> Vec<Pose> {
    let g: [f32; 6] = std::array::from_fn(|i| 0.5 * (probe[2 * i] - probe[2 * i + 1]));
    let norm = g.iter().map(|v| v * v).sum::<f32>().sqrt();
    (1..=steps)
        .map(|k| {
            let f = if norm > 1e-9 { k as f32 / norm } else { 0.0 };
            let omega = Vec3::new(g[0], g[1], g[2]) * f * step_rad;
            let mut moved = rotate_about(pose, c, exp_so3(omega));
            moved.translation += Vec3::new(g[3], g[4], g[5]) * f * step_m;
            moved
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_moves_follow_a_diagonal_ridge() {
        // A score that rises along camera x and falls along y, equally per step, and does not
        // depend on rotation: the move goes one step along (x − y)/√2, then two.
        let pose = Pose::new(Mat3::IDENTITY, Vec3::new(0.0, 0.0, 0.5));
        let mut probe = [0.0f32; 12];
        probe[6] = 1.0; // +x
        probe[7] = -1.0; // −x
        probe[8] = -1.0; // +y
        probe[9] = 1.0; // −y
        let moves = gradient_moves(&pose, pose.translation, &probe, 0.2, 0.004, 2);
        assert_eq!(moves.len(), 2);
        let h = std::f32::consts::FRAC_1_SQRT_2 * 0.004;
        for (k, m) in moves.iter().enumerate() {
            let d = m.translation - pose.translation;
            let want = Vec3::new(h, -h, 0.0) * (k + 1) as f32;
            assert!((d - want).length() < 1e-6, "{d:?} vs {want:?}");
            assert!(rotation_angle(&m.rotation) < 1e-6);
        }
        // A rotation gradient about z turns the pose about c by one rotation step.
        let mut probe = [0.0f32; 12];
        probe[4] = 2.0;
        let c = Vec3::new(0.01, 0.0, 0.5);
        let m = gradient_moves(&pose, c, &probe, 0.2, 0.004, 1)[0];
        assert!((rotation_angle(&m.rotation) - 0.2).abs() < 1e-5);
        assert!((m.transform_point(pose.inverse().transform_point(c)) - c).length() < 1e-6);
        // No gradient, no move.
        let still = gradient_moves(&pose, c, &[0.5; 12], 0.2, 0.004, 1)[0];
        assert!((still.translation - pose.translation).length() < 1e-7);
        assert!(rotation_angle(&still.rotation) < 1e-6);
    }

    fn rotation_angle(r: &Mat3) -> f32 {
        ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) * 0.5)
            .clamp(-1.0, 1.0)
            .acos()
    }

    #[test]
    fn solve6_solves_a_known_system() {
        let mut a = [[0.0; 6]; 6];
        for (i, row) in a.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                *cell = if i == j {
                    4.0
                } else {
                    1.0 / (1.0 + (i + j) as f64)
                };
            }
        }
        let x_true = [1.0, -2.0, 0.5, 3.0, 0.0, -1.0];
        let mut b = [0.0; 6];
        for i in 0..6 {
            b[i] = (0..6).map(|j| a[i][j] * x_true[j]).sum();
        }
        let x = solve6(a, b).unwrap();
        for i in 0..6 {
            assert!((x[i] - x_true[i]).abs() < 1e-12);
        }
        assert!(solve6([[0.0; 6]; 6], b).is_none());
    }

    #[test]
    fn rotating_about_a_point_keeps_it_fixed() {
        let pose = Pose::new(Mat3::from_rotation_y(0.4), Vec3::new(0.01, 0.02, 0.3));
        let c = Vec3::new(0.0, 0.0, 0.31);
        let moved = rotate_about(&pose, c, Mat3::from_rotation_x(0.7));
        let x = pose.inverse().transform_point(c);
        assert!((moved.transform_point(x) - c).length() < 1e-6);
    }
}
