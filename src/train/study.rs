//! One object's ROI study, whole: open (or resume) the journal, check the settings it was
//! created with, find the reference keypoint on the model, load the train set, run the trials
//! on parallel renderers, and keep `roi.json` and `history.png` beside the journal.
//!
//! `partpose train` parses its arguments and calls [`run_study`]; `bench train` uses the same
//! pieces ([`load_train_set`], [`workers`]).

use super::{
    evaluate, keypoint_on_model, AnchorProposals, ArticulatedModel, CacheEvent, KeypointOnModel,
    ObjectiveConfig, TrainConfig, TrainError, TrainSet, TrialParams, ATTR_FAILED_VIEWS,
    ATTR_UNREADABLE_VIEWS, CACHE_DIR,
};
use crate::dataset::Dataset;
use crate::optimize::{
    Finished, FrozenTrial, SamplerKind, SearchSpace, Study, TrialOutcome, TrialState,
};
use crate::perception::PerceptionConfig;
use crate::pose::{EstimatorConfig, ObjectModel};
use crate::render::{RenderConfig, Renderer};
use crate::roi::{mesh_hash, study_dir, study_name, Provenance, RoiFile, ROI_FILE};
use crate::stages::Stages;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Study user attribute holding the [`StudySettings`] a study was created with.
pub const SETTINGS_ATTR: &str = "partpose_settings";
/// The attribute studies written before [`SETTINGS_ATTR`] hold: `{obj_id, train_mask, config}`
/// with the whole serialised [`TrainConfig`].
const LEGACY_SETTINGS_ATTR: &str = "partpose_train";
/// Study attribute holding [`KeypointOnModel`] (or null when none was found).
pub const KEYPOINT_ATTR: &str = "keypoint_on_model";
/// Bumped when what a trial's value means changes without any setting changing (a new
/// objective, an estimator change that moves every value): a study of another version does
/// not resume.
pub const SETTINGS_VERSION: u32 = 1;

/// What a study's values depend on, and so what a resumed run must share with it. A field
/// added later takes its default when read from an older study, so a new tunable left at its
/// default keeps every study resumable; one set otherwise does not resume them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudySettings {
    pub version: u32,
    pub obj_id: u32,
    pub train_mask: bool,
    /// The mesh the study learns on ([`mesh_hash`]); `None` in studies created before it was
    /// recorded, which then match any mesh.
    #[serde(default)]
    pub mesh_sha256: Option<String>,
    /// An articulated object's URDF ([`mesh_hash`] of `models/obj_XXXXXX.urdf`): its trials
    /// also run the joint search and score joint states. Absent for a rigid object, so a
    /// rigid study's record is unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub urdf_sha256: Option<String>,
    #[serde(default = "builtin")]
    pub features: String,
    #[serde(default = "builtin")]
    pub segment: String,
    #[serde(default)]
    pub objective: ObjectiveConfig,
    /// Absent in studies recorded before the estimator was: those ran with renders.
    #[serde(default = "super::train_estimator_config_with_renders")]
    pub estimator: EstimatorConfig,
    #[serde(default)]
    pub perception: PerceptionConfig,
}

fn builtin() -> String {
    "builtin".into()
}

/// [`LEGACY_SETTINGS_ATTR`]'s record.
#[derive(Deserialize)]
struct LegacySettings {
    obj_id: u32,
    train_mask: bool,
    config: TrainConfig,
}

impl StudySettings {
    pub fn new(
        obj_id: u32,
        train_mask: bool,
        mesh: &str,
        urdf: Option<&str>,
        stages: &Stages,
        cfg: &TrainConfig,
    ) -> Self {
        StudySettings {
            version: SETTINGS_VERSION,
            obj_id,
            train_mask,
            mesh_sha256: Some(mesh.to_string()),
            urdf_sha256: urdf.map(str::to_string),
            features: stages.features.to_string(),
            segment: stages.segment.to_string(),
            objective: cfg.objective.clone(),
            estimator: cfg.estimator.clone(),
            perception: cfg.perception.clone(),
        }
    }

    /// The settings a study records, from either attribute; `Ok(None)` for a new study.
    fn of(study: &Study) -> Result<Option<(StudySettings, String)>, String> {
        let attrs = study.user_attrs();
        let text = |v: &serde_json::Value| v.as_str().map(str::to_string).unwrap_or(v.to_string());
        if let Some(v) = attrs.get(SETTINGS_ATTR) {
            let t = text(v);
            return serde_json::from_str(&t)
                .map(|s| Some((s, t.clone())))
                .map_err(|e| format!("{SETTINGS_ATTR} {t}: {e}"));
        }
        if let Some(v) = attrs.get(LEGACY_SETTINGS_ATTR) {
            let t = text(v);
            let old: LegacySettings =
                serde_json::from_str(&t).map_err(|e| format!("{LEGACY_SETTINGS_ATTR} {t}: {e}"))?;
            return Ok(Some((
                StudySettings {
                    version: SETTINGS_VERSION,
                    obj_id: old.obj_id,
                    train_mask: old.train_mask,
                    mesh_sha256: None,
                    urdf_sha256: None,
                    features: builtin(),
                    segment: builtin(),
                    objective: old.config.objective,
                    estimator: old.config.estimator,
                    perception: old.config.perception,
                },
                t,
            )));
        }
        Ok(None)
    }

    /// `now` with this study's estimator, when only the estimator keeps the study from
    /// continuing under `now` and the user did not choose one (`estimator_given`).
    pub fn adopted_by(&self, now: &StudySettings, estimator_given: bool) -> Option<StudySettings> {
        if estimator_given || self.estimator == now.estimator || self.admits(now) {
            return None;
        }
        let adopted = StudySettings {
            estimator: self.estimator.clone(),
            ..now.clone()
        };
        self.admits(&adopted).then_some(adopted)
    }

    /// Whether a study created with `self` may continue under `now`.
    pub fn admits(&self, now: &StudySettings) -> bool {
        let mesh_ok = self.mesh_sha256.is_none() || self.mesh_sha256 == now.mesh_sha256;
        mesh_ok
            && StudySettings {
                mesh_sha256: None,
                ..self.clone()
            } == StudySettings {
                mesh_sha256: None,
                ..now.clone()
            }
    }
}

/// Everything `partpose train` decides.
#[derive(Debug, Clone)]
pub struct StudyOptions {
    pub obj_id: u32,
    /// The study folder; `None`: `trials/obj_XXXXXX`.
    pub study: Option<PathBuf>,
    /// Completed trials wanted in total; more than the study has continues it.
    pub trials: usize,
    pub sampler: SamplerKind,
    pub seed: u64,
    pub train_mask: bool,
    pub jobs: usize,
    pub config: TrainConfig,
    /// Whether `config`'s estimator was chosen by the user (a train configuration naming
    /// `estimator`); if not, a resumed study keeps the estimator it recorded.
    pub estimator_given: bool,
    pub stages: Stages,
}

/// What a study reports while it runs (the command line draws bars from it).
pub trait StudyProgress {
    /// A line worth showing (the keypoint found, the train set loaded, the time taken).
    fn info(&mut self, _text: &str) {}
    fn warning(&mut self, _text: &str) {}
    /// `done` of `total` train views perceived.
    fn views(&mut self, _done: usize, _total: usize) {}
    /// `complete` of `total` trials, and the best value so far with its trial.
    fn trials(&mut self, _complete: usize, _total: usize, _best: Option<(f64, usize)>) {}
}

/// Reports nothing.
pub struct Silent;
impl StudyProgress for Silent {}

/// What a finished (or already complete) study gives.
#[derive(Debug, Clone)]
pub struct StudyOutcome {
    pub dir: PathBuf,
    pub roi: RoiFile,
    pub roi_path: PathBuf,
    pub history_path: PathBuf,
    pub completed: usize,
    /// COMPLETE trials run by this call (not by other workers on the study), and its wall
    /// time.
    pub ran: usize,
    pub seconds: f64,
}

/// One parallel worker's renderer and the object's meshes on it.
pub struct Worker {
    pub renderer: Renderer,
    pub model: ObjectModel,
    /// `Some` when the object has a URDF and the joint search is on.
    pub articulated: Option<ArticulatedModel>,
}

/// Renderers for `jobs` workers, each with the object uploaded; an articulated object's URDF
/// is loaded once and shared (each worker uploads its links on first use).
pub fn workers(
    ds: &Dataset,
    obj_id: u32,
    cfg: &TrainConfig,
    jobs: usize,
) -> Result<Vec<Worker>, TrainError> {
    let mesh = ds.load_mesh(obj_id)?;
    let object = match joint_urdf(ds, obj_id, cfg) {
        Some(path) => Some(Arc::new(
            crate::pipeline::ArticulatedObject::load(&path).map_err(|e| {
                TrainError::Articulated {
                    obj_id,
                    reason: format!("{e:#}"),
                }
            })?,
        )),
        None => None,
    };
    (0..jobs.max(1))
        .map(|_| {
            let mut renderer =
                Renderer::new(RenderConfig::default()).map_err(crate::pose::PoseError::from)?;
            let model = ObjectModel::new(&mut renderer, obj_id, &mesh, &cfg.estimator)?;
            Ok(Worker {
                renderer,
                model,
                articulated: object.clone().map(ArticulatedModel::new),
            })
        })
        .collect()
}

/// The URDF of an object whose trials run the joint search: it has one and the search is on
/// (as in the estimate job).
fn joint_urdf(ds: &Dataset, obj_id: u32, cfg: &TrainConfig) -> Option<PathBuf> {
    ds.urdf_path(obj_id)
        .filter(|_| cfg.estimator.joints.enabled)
}

/// Loads the train set, reporting the cache's progress and the entries it had to recompute.
pub fn load_train_set(
    ds: &Dataset,
    obj_id: u32,
    cfg: &TrainConfig,
    train_mask: bool,
    stages: &Stages,
    cache_dir: &Path,
    progress: &mut dyn StudyProgress,
) -> Result<TrainSet, TrainError> {
    let (mut features, mut segmenter) = stages
        .build()
        .map_err(|e| TrainError::Stages(format!("{e:#}")))?;
    let (mut hits, mut computed) = (0usize, 0usize);
    let set = TrainSet::load(
        ds,
        obj_id,
        cfg,
        train_mask,
        features.as_mut(),
        segmenter.as_mut(),
        cache_dir,
        &mut |event, n, total| {
            progress.views(n + 1, total);
            match event {
                CacheEvent::Hit { .. } => hits += 1,
                CacheEvent::Computed { .. } => computed += 1,
                CacheEvent::Skipped { image, reason } => progress.warning(&format!(
                    "train scene {} image {} skipped, counted as a view without an estimate: {reason}",
                    image.scene_id, image.im_id
                )),
                CacheEvent::Recomputed {
                    image,
                    reason,
                    path,
                } => {
                    computed += 1;
                    progress.warning(&format!(
                        "perception cache entry of scene {} image {} was unreadable ({reason}); recomputed it: {}",
                        image.scene_id,
                        image.im_id,
                        path.display()
                    ));
                }
            }
        },
    )?;
    let unreadable = set.unreadable().count();
    let failed = set.views.iter().filter(|v| v.perception.is_err()).count() - unreadable;
    progress.info(&format!(
        "object {obj_id}: {} train views in {} pairs; {unreadable} unreadable (skipped: no estimate, penalty {} each); perception {hits} cached, {computed} computed, {failed} failed ({})",
        set.views.len(),
        set.pairs.len(),
        cfg.objective.missing_view_penalty,
        cache_dir.display()
    ));
    Ok(set)
}

/// The objective a study calls: takes a free worker, evaluates, gives it back.
pub fn objective<'a>(
    pool: &'a Mutex<Vec<Worker>>,
    set: &'a TrainSet,
    cfg: &'a TrainConfig,
) -> impl Fn(&std::collections::BTreeMap<String, f64>) -> Result<TrialOutcome, String> + Sync + 'a {
    move |params| {
        let params = TrialParams::from_map(params, set.train_mask).map_err(|e| e.to_string())?;
        let mut worker = pool
            .lock()
            .map_err(|_| "worker pool poisoned".to_string())?
            .pop()
            .ok_or("no free worker (more jobs than renderers)")?;
        let eval = evaluate(
            &mut worker.renderer,
            &worker.model,
            worker.articulated.as_mut(),
            set,
            &params,
            cfg,
        );
        if let Ok(mut p) = pool.lock() {
            p.push(worker);
        }
        Ok(TrialOutcome {
            value: eval.consistency.value,
            user_attrs: eval.user_attrs(),
        })
    }
}

/// The resolved configuration recorded in roi.json.
#[derive(Serialize)]
struct Resolved<'a> {
    train: &'a TrainConfig,
    render: RenderConfig,
    features: String,
    segment: String,
}

/// What roi.json records besides the parameters.
struct Record<'a> {
    dir: &'a Path,
    opts: &'a StudyOptions,
    mesh: &'a str,
    config: &'a serde_json::Value,
}

/// roi.json from the study's best trial (`None` when its parameters do not read back).
fn roi_file(best: &FrozenTrial, completed: usize, rec: &Record<'_>) -> Option<RoiFile> {
    let params = TrialParams::from_map(&best.params, rec.opts.train_mask).ok()?;
    Some(RoiFile {
        obj_id: rec.opts.obj_id,
        roi: params.roi,
        mask_weights: params.mask_weights,
        provenance: Some(Provenance {
            study: rec.dir.display().to_string(),
            best_trial: best.number,
            objective: best.value?,
            trials: completed,
            failed_views: best
                .user_attrs
                .get(ATTR_FAILED_VIEWS)
                .and_then(|v| v.as_u64()),
            unreadable_views: best
                .user_attrs
                .get(ATTR_UNREADABLE_VIEWS)
                .and_then(|v| v.as_u64()),
            sampler: rec.opts.sampler.name().to_string(),
            seed: rec.opts.seed,
            train_mask: rec.opts.train_mask,
            mesh_sha256: Some(rec.mesh.to_string()),
            config: rec.config.clone(),
        }),
    })
}

/// Value per completed trial and the best so far.
fn write_history(study: &Study, name: &str, path: &Path) -> Result<(), TrainError> {
    let history = crate::eval::plots::StudyHistory {
        name: name.to_string(),
        dir: study.dir().to_path_buf(),
        trials: study
            .trials()
            .iter()
            .filter(|t| t.state == TrialState::Complete)
            .filter_map(|t| Some((t.number as u32, t.value?)))
            .collect(),
        failed: study
            .trials()
            .iter()
            .filter(|t| t.state == TrialState::Fail)
            .count(),
    };
    crate::eval::plots::history(path, &[history]).map_err(|e| TrainError::Write {
        reason: format!("{e:#}"),
        path: path.to_path_buf(),
    })
}

/// Runs (or resumes) one object's study to `opts.trials` completed trials and writes roi.json
/// and history.png beside its journal.
pub fn run_study(
    ds: &Dataset,
    opts: &StudyOptions,
    progress: &mut dyn StudyProgress,
) -> Result<StudyOutcome, TrainError> {
    let obj_id = opts.obj_id;
    if opts.jobs == 0 {
        return Err(TrainError::NoJobs);
    }
    ds.model(obj_id)?;
    let mut cfg = opts.config.clone();
    // `auto` is resolved for this machine before it is recorded, so that a study resumed on
    // another kind of adapter keeps drawing its trials from the same inner loop.
    if cfg.estimator.inner_loop == crate::pose::InnerLoop::Auto {
        let renderer =
            Renderer::new(RenderConfig::default()).map_err(crate::pose::PoseError::from)?;
        cfg.estimator.inner_loop = cfg.estimator.inner_loop.resolved(renderer.is_cpu());
    }
    let mesh_path = ds.model_path(obj_id)?;
    let mesh = mesh_hash(&mesh_path)?;
    let urdf = joint_urdf(ds, obj_id, &cfg)
        .map(|p| mesh_hash(&p))
        .transpose()?;
    let dir = opts
        .study
        .clone()
        .unwrap_or_else(|| study_dir(Path::new(crate::roi::DEFAULT_TRIALS_DIR), obj_id));
    std::fs::create_dir_all(&dir).map_err(|e| TrainError::Write {
        reason: e.to_string(),
        path: dir.clone(),
    })?;
    let space = SearchSpace::new(super::param_names(opts.train_mask));
    let name = study_name(obj_id);
    // Other `train` processes (and Optuna workers) may have the study open too: the journal
    // is shared trial by trial, the cache's files are written atomically.
    let mut study = Study::open(&dir, &name, &space, opts.sampler, opts.seed)?;
    let mut now = StudySettings::new(
        obj_id,
        opts.train_mask,
        &mesh,
        urdf.as_deref(),
        &opts.stages,
        &cfg,
    );
    let recorded = StudySettings::of(&study)
        .map_err(TrainError::Settings)?
        .map(|(mut old, text)| {
            // A study from before the settings recorded the mesh: the roi.json beside its
            // journal, when it has one, says which mesh it was learned on.
            if old.mesh_sha256.is_none() {
                old.mesh_sha256 = RoiFile::read(&dir.join(ROI_FILE))
                    .ok()
                    .and_then(|f| f.mesh_sha256().map(str::to_string));
            }
            (old, text)
        });
    // The estimator is the study's: unless the configuration names one, a study goes on with
    // the estimator its trials were run with (the studies in trials/ were learned with
    // renders in the inner loop, new studies draw from the viewpoint model).
    if let Some(adopted) = recorded
        .as_ref()
        .and_then(|(old, _)| old.adopted_by(&now, opts.estimator_given))
    {
        progress.info(&format!(
            "study {} goes on with the estimator it was created with",
            dir.display()
        ));
        cfg.estimator = adopted.estimator.clone();
        now = adopted;
    }
    let cfg = &cfg;
    // Kept as a JSON string: strings survive the journal exactly.
    let now_text = serde_json::to_string(&now).map_err(|e| TrainError::Settings(e.to_string()))?;
    match recorded {
        Some((old, text)) if !old.admits(&now) => {
            return Err(TrainError::OtherSettings {
                dir: dir.clone(),
                old: text,
                now: now_text,
            })
        }
        Some(_) => {}
        None => {
            // A worker starting at the same moment may have recorded its own settings first.
            let held = study.set_user_attr_if_absent(
                SETTINGS_ATTR,
                serde_json::Value::String(now_text.clone()),
            )?;
            if held.as_str() != Some(now_text.as_str()) {
                if let Some((old, text)) =
                    StudySettings::of(&study).map_err(TrainError::Settings)?
                {
                    if !old.admits(&now) {
                        return Err(TrainError::OtherSettings {
                            dir: dir.clone(),
                            old: text,
                            now: now_text,
                        });
                    }
                }
            }
        }
    }
    let resolved = serde_json::to_value(Resolved {
        train: cfg,
        render: RenderConfig::default(),
        features: opts.stages.features.to_string(),
        segment: opts.stages.segment.to_string(),
    })
    .map_err(|e| TrainError::Settings(e.to_string()))?;
    let record = Record {
        dir: &dir,
        opts,
        mesh: &mesh,
        config: &resolved,
    };
    let before = study.completed();
    // Where the reference keypoint lies on the model: found once, kept with the study so that
    // a resumed run proposes what an uninterrupted one would have. A study that already has
    // its trials proposes nothing and needs no keypoint.
    let keypoint = match study.user_attrs().get(KEYPOINT_ATTR) {
        _ if before >= opts.trials || cfg.anchor_every == 0 => None,
        Some(v) => serde_json::from_value::<Option<KeypointOnModel>>(v.clone()).map_err(|e| {
            TrainError::Settings(format!(
                "study attribute {KEYPOINT_ATTR} of {}: {e}",
                dir.display()
            ))
        })?,
        None => {
            let (mut features, _) = opts
                .stages
                .build()
                .map_err(|e| TrainError::Stages(format!("{e:#}")))?;
            let reference = crate::perception::load_reference(ds, obj_id, features.as_mut())
                .map_err(|source| TrainError::Reference { obj_id, source })?;
            let mesh = ds.load_mesh(obj_id)?;
            let mut renderer =
                Renderer::new(RenderConfig::default()).map_err(crate::pose::PoseError::from)?;
            let found = keypoint_on_model(&mut renderer, &mesh, &reference, features.as_mut())?;
            let value =
                serde_json::to_value(found).map_err(|e| TrainError::Settings(e.to_string()))?;
            // Of workers starting together, the first to record it wins; all use that one.
            let held = study.set_user_attr_if_absent(KEYPOINT_ATTR, value)?;
            serde_json::from_value::<Option<KeypointOnModel>>(held).map_err(|e| {
                TrainError::Settings(format!(
                    "study attribute {KEYPOINT_ATTR} of {}: {e}",
                    dir.display()
                ))
            })?
        }
    };
    if before < opts.trials {
        match &keypoint {
            Some(k) => progress.info(&format!(
                "reference keypoint on the model: m = ({:.3}, {:.3}, {:.3}), similarity {:.2} (render {})",
                k.in_box[0], k.in_box[1], k.in_box[2], k.similarity, k.view
            )),
            None if cfg.anchor_every > 0 => {
                progress.info("reference keypoint on the model: not found in any render")
            }
            None => {}
        }
    }
    let proposals = AnchorProposals {
        seed: opts.seed,
        every: cfg.anchor_every,
        after: study.config().tpe.n_startup_trials,
        keypoint,
    };
    study.wrap_sampler(|inner| Box::new(proposals.around(inner)));
    let roi_path = dir.join(ROI_FILE);
    let history_path = dir.join("history.png");
    let started = Instant::now();
    // COMPLETE trials this process ran (other workers' count towards `completed` only).
    let mut ran = 0usize;
    if before < opts.trials {
        let set = load_train_set(
            ds,
            obj_id,
            cfg,
            opts.train_mask,
            &opts.stages,
            &dir.join(CACHE_DIR),
            progress,
        )?;
        let pool = Mutex::new(workers(ds, obj_id, cfg, opts.jobs)?);
        let mut best = study.best().and_then(|t| Some((t.value?, t.number)));
        progress.trials(before, opts.trials, best);
        // roi.json follows the study's best trial (any worker's) as the study runs, so a
        // killed run leaves one.
        let mut on_trial = |f: &Finished| {
            if f.trial.state == TrialState::Complete {
                ran += 1;
            }
            if let Some(t) = &f.best {
                if let Some(v) = t.value.filter(|v| best.is_none_or(|(b, _)| *v < b)) {
                    best = Some((v, t.number));
                    if let Some(file) = roi_file(t, f.complete, &record) {
                        if let Err(e) = file.write(&roi_path) {
                            progress.warning(&e.to_string());
                        }
                    }
                }
            }
            progress.trials(f.complete, opts.trials, best);
        };
        study.optimize(
            opts.trials,
            opts.jobs,
            objective(&pool, &set, cfg),
            &mut on_trial,
        )?;
    }
    // Other workers may have finished trials since our last one.
    study.refresh()?;
    let file = study
        .best()
        .and_then(|best| roi_file(best, study.completed(), &record))
        .ok_or(TrainError::NoTrial { dir: dir.clone() })?;
    file.write(&roi_path)?;
    write_history(&study, &name, &history_path)?;
    Ok(StudyOutcome {
        dir,
        roi: file,
        roi_path,
        history_path,
        completed: study.completed(),
        ran,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> StudySettings {
        StudySettings::new(
            3,
            false,
            "sha256:aa",
            None,
            &Stages::default(),
            &TrainConfig::default(),
        )
    }

    #[test]
    fn a_study_goes_on_with_the_estimator_it_recorded_unless_one_is_given() {
        let now = settings();
        assert_eq!(now.estimator.inner_loop, crate::pose::InnerLoop::Auto);
        // A study learned before the viewpoint model: no inner loop or shift cut recorded.
        let mut stored = serde_json::to_value(&now).unwrap();
        let est = stored["estimator"].as_object_mut().unwrap();
        est.remove("inner_loop");
        est.remove("coarse_shift_keep");
        let old: StudySettings = serde_json::from_value(stored.clone()).unwrap();
        assert_eq!(
            old.estimator,
            super::super::train_estimator_config_with_renders()
        );
        assert!(!old.admits(&now));
        let adopted = old
            .adopted_by(&now, false)
            .expect("adopts its own estimator");
        assert!(old.admits(&adopted));
        assert_eq!(adopted.estimator.inner_loop, crate::pose::InnerLoop::Render);
        assert_eq!(adopted.estimator.coarse_shift_keep, 0);
        // An estimator the user chose is not replaced: the study refuses it as before.
        assert!(old.adopted_by(&now, true).is_none());
        // Nor does adopting the estimator hide another setting's difference.
        stored["objective"]["w_r"] = serde_json::json!(0.2);
        let other: StudySettings = serde_json::from_value(stored).unwrap();
        assert!(other.adopted_by(&now, false).is_none());
        // A record without any estimator ran the renders.
        let mut bare = serde_json::to_value(&now).unwrap();
        bare.as_object_mut().unwrap().remove("estimator");
        let bare: StudySettings = serde_json::from_value(bare).unwrap();
        assert_eq!(bare.estimator.inner_loop, crate::pose::InnerLoop::Render);
    }

    #[test]
    fn a_study_resumes_when_only_a_new_default_setting_is_missing() {
        let now = settings();
        // A study recorded before `hole_credit` existed: the field is absent from its record.
        let mut stored = serde_json::to_value(&now).unwrap();
        stored["estimator"]["fine_score"]
            .as_object_mut()
            .unwrap()
            .remove("hole_credit");
        let old: StudySettings = serde_json::from_value(stored.clone()).unwrap();
        assert!(old.admits(&now));
        // A setting the study was created with at another value refuses it.
        stored["objective"]["w_r"] = serde_json::json!(0.2);
        let other: StudySettings = serde_json::from_value(stored).unwrap();
        assert!(!other.admits(&now));
        // Another mesh refuses; a study that recorded none (older format) admits any.
        let mut mesh = now.clone();
        mesh.mesh_sha256 = Some("sha256:bb".into());
        assert!(!mesh.admits(&now));
        mesh.mesh_sha256 = None;
        assert!(mesh.admits(&now));
        let mut version = now.clone();
        version.version += 1;
        assert!(!version.admits(&now));
    }

    #[test]
    fn a_rigid_record_has_no_urdf_and_an_articulated_study_needs_its_own() {
        let rigid = settings();
        assert!(serde_json::to_value(&rigid)
            .unwrap()
            .get("urdf_sha256")
            .is_none());
        let articulated = StudySettings {
            urdf_sha256: Some("sha256:cc".into()),
            ..rigid.clone()
        };
        // A study recorded without the joint objective does not go on with it, nor the reverse.
        assert!(!rigid.admits(&articulated));
        assert!(!articulated.admits(&rigid));
        let text = serde_json::to_string(&articulated).unwrap();
        let back: StudySettings = serde_json::from_str(&text).unwrap();
        assert!(back.admits(&articulated));
    }
}
