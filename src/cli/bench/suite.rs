//! `partpose bench suite`: the generalisation suite (docs/generalisation.md). Writes a variant
//! set with `synth --variants K --seed S`, learns each instance's ROI on its train split
//! (`train`), estimates every test image with the four methods — the learned ROI, the rigid
//! part's box from the generator's record (`--roi rigid-box`), training-free and
//! whole-object — and prints success (30 mm / 0.3 rad) and time per image per category and per
//! instance, the worst instances with why they failed, and success by capture condition.
//!
//! Every step is this binary run as a child process (as `demo` does), and every step's output
//! is reused when it exists, so a killed suite resumes. The tables go to stdout and to
//! `OUT/suite.md`, the numbers to `OUT/suite.json`.

use crate::cli::{run_step, run_to, s};
use crate::dataset::{Dataset, ImageId, MaskKind, Split};
use crate::eval::lookalike::{Comparison, LookAlikeRule, RigidPart};
use crate::synth::variants::{SceneVariant, Variant, Visibility, FIRST_REPORTING_SEED};
use anyhow::Context;
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Success thresholds of the PartPose paper.
const SUCCESS_T_MM: f32 = 30.0;
const SUCCESS_R_RAD: f32 = 0.3;
/// A failure whose ROI point lies further than this from the truth's is the front end's.
const PERCEPTION_MISS_MM: f32 = 30.0;
/// ... unless it lies within this of the rigid part's box at the true pose.
const PART_MARGIN_MM: f32 = 10.0;

#[derive(clap::Args)]
pub struct SuiteArgs {
    /// Variant seed: below 1000 development data, from 1000 up reporting only.
    #[arg(long, default_value_t = FIRST_REPORTING_SEED)]
    pub seed: u64,
    /// Instances per category.
    #[arg(long, default_value_t = 10)]
    pub variants: u32,
    /// Output folder (default suite_seed<S>_k<K>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Trials per instance for the learned ROI.
    #[arg(long, default_value_t = 24)]
    pub trials: usize,
    /// Estimate every N-th test (image, object) pair.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Worker threads for train and estimate (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Methods to run (default all): learned, rigid_box, training_free, whole_object.
    #[arg(long, value_delimiter = ',')]
    pub methods: Vec<String>,
    /// Passed to synth: train and test patterns × views per instance.
    #[arg(long)]
    pub train_views: Option<String>,
    #[arg(long)]
    pub test_views: Option<String>,
}

/// (name, estimate flags; `None` = the learned ROI from the suite's studies).
const METHODS: [(&str, &[&str]); 4] = [
    ("learned", &[]),
    ("rigid_box", &["--roi", "rigid-box"]),
    ("training_free", &["--training-free"]),
    ("whole_object", &["--whole-object"]),
];

/// One estimate row of a method's results.jsonl, as far as the suite reads it.
#[derive(Debug, Clone, Deserialize)]
struct Row {
    scene_id: u32,
    im_id: u32,
    obj_id: u32,
    status: String,
    reason: Option<String>,
    #[serde(default)]
    roi: Option<crate::roi::RoiParams>,
    #[serde(default)]
    score: Option<f32>,
    #[serde(default)]
    score_at_truth: Option<f32>,
    #[serde(default)]
    p_camera_mm: Option<[f32; 3]>,
    #[serde(default)]
    time_s: Option<f64>,
    #[serde(default)]
    t_err_mm: Option<f32>,
    #[serde(default)]
    r_err_rad: Option<f32>,
    #[serde(default)]
    camera_from_object: Option<crate::geometry::Pose>,
}

/// Why an estimate failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    /// The pipeline gave no pose (its reason is in results.jsonl).
    NoPose,
    /// The ROI point was more than 30 mm from the truth's: keypoint or mask wrong.
    Perception,
    /// The truth scores higher than the pose found: the search did not reach it.
    SearchMiss,
    /// The pose found scores at least as high as the truth: the comparison preferred it.
    Score,
}

impl Outcome {
    fn name(&self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::NoPose => "no pose",
            Outcome::Perception => "perception",
            Outcome::SearchMiss => "search miss",
            Outcome::Score => "score",
        }
    }
}

/// One classified estimate.
#[derive(Debug, Clone, Serialize)]
pub struct Item {
    pub method: String,
    pub obj_id: u32,
    pub scene_id: u32,
    pub im_id: u32,
    pub outcome: Outcome,
    pub time_s: f64,
    pub t_err_mm: Option<f32>,
    pub r_err_rad: Option<f32>,
    pub p_err_mm: Option<f32>,
    /// Perception failures: where the ROI point projects in the image ("rigid part",
    /// "flexible part", "elsewhere" for clutter or table), from the dataset's masks.
    pub p_lands_on: Option<String>,
    /// Search-miss and score failures: whether the rigid part at the truth turned by the
    /// estimate's rotation error looks as it does at the truth from this camera
    /// (`eval::lookalike`); `None` where it could not be cast.
    pub looks_alike: Option<bool>,
    /// How the two casts differed.
    pub turn_comparison: Option<Comparison>,
    pub reason: Option<String>,
}

#[derive(Debug, Default, Clone, Copy, Serialize)]
pub struct Tally {
    pub n: usize,
    pub success: usize,
    pub time_s: f64,
}

impl Tally {
    fn add(&mut self, item: &Item) {
        self.n += 1;
        self.success += (item.outcome == Outcome::Success) as usize;
        self.time_s += item.time_s;
    }
    fn rate(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            100.0 * self.success as f64 / self.n as f64
        }
    }
    fn ms(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            1000.0 * self.time_s / self.n as f64
        }
    }
}

/// Classifies every row of a method's results against the dataset's ground truth.
fn classify(ds: &Dataset, method: &str, rows: &[Row]) -> anyhow::Result<Vec<Item>> {
    let mut gts = BTreeMap::new();
    // Each object's rigid-part box, read once (`None`: the dataset records none).
    let mut rigid_boxes: BTreeMap<u32, Option<(Vec3, Vec3)>> = BTreeMap::new();
    // Each object's rigid part for the look-alike test, built on its first pose-stage failure.
    let mut parts: BTreeMap<u32, Option<RigidPart>> = BTreeMap::new();
    let rule = LookAlikeRule::default();
    let mut out = Vec::new();
    for r in rows {
        if let std::collections::btree_map::Entry::Vacant(e) = gts.entry(r.scene_id) {
            e.insert(ds.scene_gt(Split::Test, r.scene_id)?.unwrap_or_default());
        }
        let truth = gts[&r.scene_id]
            .get(&r.im_id)
            .and_then(|v| v.iter().find(|g| g.obj_id == r.obj_id))
            .map(|g| g.camera_from_object);
        let p_err_mm = match (truth, &r.p_camera_mm, &r.roi) {
            (Some(t), Some(p), Some(roi)) => {
                let b = ds.model(r.obj_id)?.bounds;
                let centre = b.min + Vec3::new(roi.mx, roi.my, roi.mz) * b.size;
                Some((Vec3::from(*p) - t.transform_point(centre) * 1000.0).length())
            }
            _ => None,
        };
        let ok = r.status == "ok";
        let success = ok
            && r.t_err_mm.is_some_and(|t| t <= SUCCESS_T_MM)
            && r.r_err_rad.is_some_and(|e| e <= SUCCESS_R_RAD);
        // A ROI point far from the ROI's centre is still on the part when the part is large:
        // p lies on the visible surface, up to half the part's extent from its centre. Within
        // PART_MARGIN_MM of the rigid part's recorded box (at the true pose), the failure is
        // the pose stage's.
        let mut on_part = || match (truth, &r.p_camera_mm) {
            (Some(t), Some(p)) => rigid_boxes
                .entry(r.obj_id)
                .or_insert_with(|| crate::dataset::rigid_box(&ds.root, r.obj_id).ok())
                .is_some_and(|rigid| on_rigid_part(&t, Vec3::from(*p) / 1000.0, rigid)),
            _ => false,
        };
        let outcome = if success {
            Outcome::Success
        } else if !ok {
            Outcome::NoPose
        } else if p_err_mm.is_some_and(|e| e > PERCEPTION_MISS_MM) && !on_part() {
            Outcome::Perception
        } else if matches!((r.score, r.score_at_truth), (Some(s), Some(t)) if t > s) {
            Outcome::SearchMiss
        } else {
            Outcome::Score
        };
        // Where the ROI point fell, for perception failures only (two mask reads per row).
        let p_lands_on = match (&r.p_camera_mm, outcome) {
            (Some(p), Outcome::Perception) => lands_on(ds, r, Vec3::from(*p) / 1000.0)?,
            _ => None,
        };
        let turn_comparison = match (outcome, truth, &r.camera_from_object) {
            (Outcome::SearchMiss | Outcome::Score, Some(t), Some(est)) => {
                let rigid = *rigid_boxes
                    .entry(r.obj_id)
                    .or_insert_with(|| crate::dataset::rigid_box(&ds.root, r.obj_id).ok());
                let part = parts.entry(r.obj_id).or_insert_with(|| {
                    let (centre, half) = rigid?;
                    RigidPart::new(&ds.load_mesh(r.obj_id).ok()?, centre, half)
                });
                let id = ImageId {
                    split: Split::Test,
                    scene_id: r.scene_id,
                    im_id: r.im_id,
                };
                part.as_ref()
                    .map(|part| -> anyhow::Result<Comparison> {
                        Ok(part.compare(&ds.intrinsics(id)?, &t, est.rotation, &rule))
                    })
                    .transpose()?
            }
            _ => None,
        };
        let looks_alike = turn_comparison.map(|c| c.alike(&rule));
        out.push(Item {
            method: method.to_string(),
            obj_id: r.obj_id,
            scene_id: r.scene_id,
            im_id: r.im_id,
            outcome,
            time_s: r.time_s.unwrap_or(0.0),
            t_err_mm: r.t_err_mm,
            r_err_rad: r.r_err_rad,
            p_err_mm,
            p_lands_on,
            looks_alike,
            turn_comparison,
            reason: r.reason.clone(),
        });
    }
    Ok(out)
}

/// Whether camera point `p` (metres) lies within [`PART_MARGIN_MM`] of the rigid part's box
/// (`(centre, half size)` in the model frame, metres) at the true pose `truth`.
fn on_rigid_part(truth: &crate::geometry::Pose, p: Vec3, (centre, half): (Vec3, Vec3)) -> bool {
    let q = truth.inverse().transform_point(p) - centre;
    (q.abs() - half).max_element() <= PART_MARGIN_MM / 1000.0
}

/// What the pixel of camera point `p` shows, by the image's `mask_rigid` and `mask_visib`.
fn lands_on(ds: &Dataset, r: &Row, p: Vec3) -> anyhow::Result<Option<String>> {
    let id = ImageId {
        split: Split::Test,
        scene_id: r.scene_id,
        im_id: r.im_id,
    };
    let k = ds.intrinsics(id)?;
    let Some(uv) = k.project(p) else {
        return Ok(None);
    };
    let (u, v) = (uv.x.round(), uv.y.round());
    if u < 0.0 || v < 0.0 || u >= k.width as f32 || v >= k.height as f32 {
        return Ok(Some("outside the image".into()));
    }
    let at = |kind| -> Option<bool> {
        ds.load_mask(id, kind, 0)
            .ok()
            .map(|m| m.get_pixel(u as u32, v as u32).0[0] > 0)
    };
    Ok(match (at(MaskKind::Rigid), at(MaskKind::Visib)) {
        (Some(true), _) => Some("rigid part".into()),
        (_, Some(true)) => Some("flexible part".into()),
        (Some(false), Some(false)) => Some("elsewhere".into()),
        _ => None,
    })
}

fn read_rows(jsonl: &Path) -> anyhow::Result<Vec<Row>> {
    let text = std::fs::read_to_string(jsonl)
        .with_context(|| format!("cannot read {}", jsonl.display()))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{} line {}: not a result row", jsonl.display(), i + 1))
        })
        .collect()
}

/// The suite's numbers, as written to suite.json.
#[derive(Debug, Serialize)]
pub struct SuiteReport {
    pub seed: u64,
    pub reporting: bool,
    pub per_category: u32,
    pub methods: Vec<String>,
    pub items: Vec<Item>,
}

fn fmt_rate(t: &Tally) -> String {
    if t.n == 0 {
        "–".into()
    } else {
        format!("{:.1} ({}/{})", t.rate(), t.success, t.n)
    }
}

/// The tables of a finished suite (markdown).
pub fn tables(
    ds: &Dataset,
    variants: &[Variant],
    methods: &[String],
    items: &[Item],
    seed: u64,
) -> anyhow::Result<String> {
    let mut md = String::new();
    let kind = if seed >= FIRST_REPORTING_SEED {
        "reporting seed: nothing was tuned on it"
    } else {
        "development seed: may be tuned on, not a generalisation figure"
    };
    writeln!(
        md,
        "# Generalisation suite, seed {seed} ({kind})\n\n{} instances; success = translation ≤ {SUCCESS_T_MM} mm and rotation ≤ {SUCCESS_R_RAD} rad; ms = wall time per image (estimate's own measure).\n",
        variants.len()
    )?;
    let by = |f: &dyn Fn(&Item) -> Option<String>| {
        let mut m: BTreeMap<(String, String), Tally> = BTreeMap::new();
        for it in items {
            if let Some(key) = f(it) {
                m.entry((key, it.method.clone())).or_default().add(it);
            }
        }
        m
    };
    let cat_of: BTreeMap<u32, &Variant> = variants.iter().map(|v| (v.obj_id, v)).collect();
    let table = |md: &mut String, title: &str, m: &BTreeMap<(String, String), Tally>| {
        let mut keys: Vec<&String> = m.keys().map(|(k, _)| k).collect();
        keys.dedup();
        let _ = writeln!(md, "## {title}\n");
        let _ = write!(md, "| {title} |");
        for me in methods {
            let _ = write!(md, " {me} % | {me} ms |");
        }
        let _ = writeln!(md);
        let _ = writeln!(md, "|---|{}", "---|---|".repeat(methods.len()));
        for k in keys {
            let _ = write!(md, "| {k} |");
            for me in methods {
                let t = m.get(&(k.clone(), me.clone())).copied().unwrap_or_default();
                let _ = write!(md, " {} | {:.0} |", fmt_rate(&t), t.ms());
            }
            let _ = writeln!(md);
        }
        let _ = writeln!(md);
    };
    let per_cat = by(&|it| {
        cat_of
            .get(&it.obj_id)
            .map(|v| v.category.name().to_string())
    });
    let mut all = by(&|_| Some("all".to_string()));
    all.extend(per_cat);
    table(&mut md, "category", &all);
    let per_inst = by(&|it| {
        cat_of
            .get(&it.obj_id)
            .map(|v| format!("{:02} {} {}", v.obj_id, v.category.name(), v.family))
    });
    table(&mut md, "instance", &per_inst);

    // Capture conditions: what the scene was.
    let mut scene_info: BTreeMap<u32, SceneVariant> = BTreeMap::new();
    let mut visib: BTreeMap<(u32, u32), Visibility> = BTreeMap::new();
    for sc in ds.scenes(Split::Test) {
        let dir = ds.scene_dir(Split::Test, sc);
        if let Ok(text) = std::fs::read_to_string(dir.join("scene_variant.json")) {
            if let Ok(v) = serde_json::from_str::<SceneVariant>(&text) {
                scene_info.insert(sc, v);
            }
        }
        if let Ok(text) = std::fs::read_to_string(dir.join("scene_gt_info.json")) {
            if let Ok(m) = serde_json::from_str::<BTreeMap<u32, Vec<Visibility>>>(&text) {
                for (im, v) in m {
                    if let Some(first) = v.first() {
                        visib.insert((sc, im), *first);
                    }
                }
            }
        }
    }
    type KeyFn<'a> = Box<dyn Fn(&SceneVariant, Option<&Visibility>) -> Vec<String> + 'a>;
    let conditions: Vec<(&str, KeyFn)> = vec![
        ("sensor", Box::new(|s, _| vec![s.sensor.clone()])),
        (
            "depth_scale",
            Box::new(|s, _| vec![format!("{}", s.depth_scale)]),
        ),
        (
            "rest pose",
            Box::new(|s, _| {
                let mut v = vec![s.rest.clone()];
                if s.lean_rad != 0.0 {
                    v.push("leaning".into());
                }
                v
            }),
        ),
        (
            "clutter",
            Box::new(|s, _| {
                let mut v = Vec::new();
                if s.occluder {
                    v.push("occluder".into());
                }
                if s.crossing {
                    v.push("flexible part across".into());
                }
                if v.is_empty() {
                    v.push("neither".into());
                }
                v
            }),
        ),
        (
            "rigid part visible",
            Box::new(|_, vis| {
                let f = vis.map(|v| v.rigid_visib_fract).unwrap_or(1.0);
                vec![if f < 0.4 {
                    "< 40 %".into()
                } else if f < 0.8 {
                    "40–80 %".into()
                } else if f < 0.999 {
                    "80–99.9 %".into()
                } else {
                    "100 %".into()
                }]
            }),
        ),
        ("lighting", Box::new(|s, _| s.lighting.clone())),
        ("table", Box::new(|s, _| vec![s.table.clone()])),
    ];
    for (name, f) in &conditions {
        let mut m: BTreeMap<(String, String), Tally> = BTreeMap::new();
        for it in items {
            let Some(sv) = scene_info.get(&it.scene_id) else {
                continue;
            };
            for key in f(sv, visib.get(&(it.scene_id, it.im_id))) {
                m.entry((key, it.method.clone())).or_default().add(it);
            }
        }
        table(&mut md, name, &m);
    }

    // Why the failures failed.
    writeln!(md, "## failures by cause\n")?;
    writeln!(
        md,
        "| method | no pose | perception | search miss | score | right place, wrong turn | of these, a turn the image cannot show |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for me in methods {
        let count = |o: Outcome| {
            items
                .iter()
                .filter(|i| &i.method == me && i.outcome == o)
                .count()
        };
        // Failures whose translation is within the threshold: the part was found and only
        // its rotation is wrong (a near-symmetric part turned in place, most often).
        let turned: Vec<&Item> = items
            .iter()
            .filter(|i| {
                &i.method == me
                    && matches!(i.outcome, Outcome::SearchMiss | Outcome::Score)
                    && i.t_err_mm.is_some_and(|t| t <= SUCCESS_T_MM)
            })
            .collect();
        let unseen = turned
            .iter()
            .filter(|i| i.looks_alike == Some(true))
            .count();
        writeln!(
            md,
            "| {me} | {} | {} | {} | {} | {} | {unseen} |",
            count(Outcome::NoPose),
            count(Outcome::Perception),
            count(Outcome::SearchMiss),
            count(Outcome::Score),
            turned.len(),
        )?;
    }
    writeln!(md)?;
    writeln!(
        md,
        "Perception failures by where the ROI point falls in the image (from the masks):\n"
    )?;
    writeln!(md, "| method | rigid part (depth or pixel off) | flexible part | elsewhere (clutter, table) | outside / unknown |")?;
    writeln!(md, "|---|---|---|---|---|")?;
    for me in methods {
        let on = |what: Option<&str>| {
            items
                .iter()
                .filter(|i| {
                    &i.method == me
                        && i.outcome == Outcome::Perception
                        && match what {
                            Some(w) => i.p_lands_on.as_deref() == Some(w),
                            None => !matches!(
                                i.p_lands_on.as_deref(),
                                Some("rigid part" | "flexible part" | "elsewhere")
                            ),
                        }
                })
                .count()
        };
        writeln!(
            md,
            "| {me} | {} | {} | {} | {} |",
            on(Some("rigid part")),
            on(Some("flexible part")),
            on(Some("elsewhere")),
            on(None)
        )?;
    }
    writeln!(
        md,
        "\nperception: the ROI point is over {PERCEPTION_MISS_MM} mm from the truth's and over {PART_MARGIN_MM} mm outside the rigid part's box at the true pose (keypoint or mask wrong); search miss: the truth scores higher than the pose found; score: the pose found scores at least as high as the truth (`score_at_truth`); right place, wrong turn: search-miss and score failures within {SUCCESS_T_MM} mm; a turn the image cannot show: the rigid part at the truth turned by the estimate's rotation error looks as it does at the truth from this camera (silhouette IoU ≥ 0.9, depth within 2 mm at the 95th percentile, albedo differing on ≤ 2 % of the overlap), so no score comparing the part with this image can prefer the truth.\n"
    )?;

    // The worst instances under the first method.
    if let Some(first) = methods.first() {
        let mut per: Vec<(u32, Tally)> = Vec::new();
        for v in variants {
            let mut t = Tally::default();
            for it in items
                .iter()
                .filter(|i| &i.method == first && i.obj_id == v.obj_id)
            {
                t.add(it);
            }
            if t.n > 0 {
                per.push((v.obj_id, t));
            }
        }
        per.sort_by(|a, b| a.1.rate().total_cmp(&b.1.rate()).then(a.0.cmp(&b.0)));
        writeln!(md, "## worst instances ({first})\n")?;
        for (obj, t) in per.iter().take(5) {
            let v = cat_of[obj];
            let mut causes: BTreeMap<&str, usize> = BTreeMap::new();
            let mut examples = Vec::new();
            for it in items
                .iter()
                .filter(|i| &i.method == first && i.obj_id == *obj && i.outcome != Outcome::Success)
            {
                *causes.entry(it.outcome.name()).or_default() += 1;
                if examples.len() < 3 {
                    examples.push(format!(
                        "{}/{}: {} (t {:.1} mm, r {:.2} rad, p off {:.0} mm)",
                        it.scene_id,
                        it.im_id,
                        it.outcome.name(),
                        it.t_err_mm.unwrap_or(f32::NAN),
                        it.r_err_rad.unwrap_or(f32::NAN),
                        it.p_err_mm.unwrap_or(f32::NAN)
                    ));
                }
            }
            let causes: Vec<String> = causes.iter().map(|(k, n)| format!("{k} {n}")).collect();
            writeln!(
                md,
                "- object {obj} ({} {}): {}; {}; e.g. {}",
                v.category.name(),
                v.family,
                fmt_rate(t),
                if causes.is_empty() {
                    "no failures".to_string()
                } else {
                    causes.join(", ")
                },
                examples.join("; ")
            )?;
        }
    }
    Ok(md)
}

pub fn run(args: SuiteArgs) -> anyhow::Result<()> {
    if args.jobs == Some(0) {
        anyhow::bail!("--jobs must be at least 1");
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("suite_seed{}_k{}", args.seed, args.variants)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let data = out.join("data");
    let trials = out.join("trials");
    let results = out.join("results");
    std::fs::create_dir_all(&results)?;
    let jobs = args.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let methods: Vec<String> = if args.methods.is_empty() {
        METHODS.iter().map(|(m, _)| m.to_string()).collect()
    } else {
        for m in &args.methods {
            if !METHODS.iter().any(|(n, _)| n == m) {
                anyhow::bail!(
                    "--methods: unknown method '{m}' (learned, rigid_box, training_free, whole_object)"
                );
            }
        }
        args.methods.clone()
    };
    if args.seed < FIRST_REPORTING_SEED {
        eprintln!(
            "suite: seed {} is a development seed (< {FIRST_REPORTING_SEED}): fine for choosing defaults, not a generalisation figure",
            args.seed
        );
    }

    // 1. The variant set.
    let mut a = vec![
        "synth".to_string(),
        "--variants".into(),
        args.variants.to_string(),
        "--seed".into(),
        args.seed.to_string(),
        "--quiet".into(),
    ];
    if let Some(t) = &args.train_views {
        a.extend(["--train-views".into(), t.clone()]);
    }
    if let Some(t) = &args.test_views {
        a.extend(["--test-views".into(), t.clone()]);
    }
    crate::cli::synth_once(&data, a)?;
    let ds = Dataset::open(&data)?;
    let variants: Vec<Variant> = {
        let path = data.join("models").join("variants.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
    };

    // 2. Learned ROIs.
    if methods.iter().any(|m| m == "learned") {
        for v in &variants {
            run_step(
                &format!("train object {}", v.obj_id),
                &[
                    "train".into(),
                    "--dataset".into(),
                    s(&data),
                    "--obj-id".into(),
                    v.obj_id.to_string(),
                    "--study".into(),
                    s(&crate::roi::study_dir(&trials, v.obj_id)),
                    "--trials".into(),
                    args.trials.to_string(),
                    "--jobs".into(),
                    jobs.to_string(),
                ],
            )?;
        }
    }

    // 3. Every method on the test split.
    let mut items = Vec::new();
    for me in &methods {
        let flags = METHODS
            .iter()
            .find(|(n, _)| n == me)
            .map(|(_, f)| *f)
            .unwrap_or(&[]);
        let csv = results.join(format!("{me}.csv"));
        let mut a: Vec<String> = vec![
            "estimate".into(),
            "--dataset".into(),
            s(&data),
            "--split".into(),
            "test".into(),
            "--trials".into(),
            s(&trials),
            "--stride".into(),
            args.stride.max(1).to_string(),
            "--jobs".into(),
            jobs.to_string(),
            // The table counts failed pairs; they do not stop the suite.
            "--allow-failures".into(),
        ];
        a.extend(flags.iter().map(|f| f.to_string()));
        run_to(&format!("estimate {me}"), &csv, a)?;
        let rows = read_rows(&csv.with_extension("jsonl"))?;
        items.extend(classify(&ds, me, &rows)?);
    }

    // 4. Tables.
    let md = tables(&ds, &variants, &methods, &items, args.seed)?;
    println!("{md}");
    std::fs::write(out.join("suite.md"), &md)?;
    let report = SuiteReport {
        seed: args.seed,
        reporting: args.seed >= FIRST_REPORTING_SEED,
        per_category: args.variants,
        methods,
        items,
    };
    std::fs::write(
        out.join("suite.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )?;
    eprintln!(
        "suite: wrote {} and suite.json",
        out.join("suite.md").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use glam::Mat3;

    #[test]
    fn a_point_on_a_large_part_is_not_a_perception_miss() {
        // A 128 × 72 × 50 mm housing 0.5 m in front of the camera, turned a quarter about z.
        let truth = Pose::new(
            Mat3::from_rotation_z(std::f32::consts::FRAC_PI_2),
            Vec3::new(0.0, 0.0, 0.5),
        );
        let rigid = (Vec3::ZERO, Vec3::new(0.064, 0.036, 0.025));
        let at = |x: f32, y: f32, z: f32| truth.transform_point(Vec3::new(x, y, z));
        // The middle of a face and a corner: 25 and 73 mm from the centre, both on the part.
        assert!(on_rigid_part(&truth, at(0.0, 0.0, 0.025), rigid));
        assert!(on_rigid_part(&truth, at(0.064, 0.036, 0.025), rigid));
        // 9 mm beyond the end face is within the margin, 15 mm is not.
        assert!(on_rigid_part(&truth, at(0.073, 0.0, 0.0), rigid));
        assert!(!on_rigid_part(&truth, at(0.079, 0.0, 0.0), rigid));
        // 51 mm from the centre across the narrow side is off it.
        assert!(!on_rigid_part(&truth, at(0.0, 0.051, 0.0), rigid));
    }
}
