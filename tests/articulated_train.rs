//! ROI learning on an articulated object: a tiny study on the synthetic drawer unit (object 8,
//! one prismatic joint) runs the joint search in every view and records the joints'
//! disagreement and the anchor link the ROI chose in every trial.

use partpose::dataset::Dataset;
use partpose::optimize::{SamplerKind, SearchSpace, Study, TrialState};
use partpose::stages::Stages;
use partpose::synth::{synthesize, SynthConfig};
use partpose::train::{self, StudyOptions, TrainConfig};

#[test]
fn an_articulated_study_records_joint_disagreement_per_trial() {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let data = tempfile::tempdir().unwrap();
    let mut cfg = SynthConfig {
        articulated: true,
        objects: vec![8],
        ..SynthConfig::default()
    };
    cfg.views.train_patterns = 1;
    cfg.views.train_views = 3;
    cfg.views.test_patterns = 1;
    cfg.views.test_elevations_deg = vec![60.0];
    cfg.views.test_azimuths = 2;
    synthesize(data.path(), &cfg, &|_, _| {}).unwrap();
    let ds = Dataset::open(data.path()).unwrap();
    assert!(ds.urdf_path(8).is_some());

    let study = data.path().join("study");
    let opts = StudyOptions {
        obj_id: 8,
        study: Some(study.clone()),
        trials: 3,
        sampler: SamplerKind::Tpe,
        seed: 1,
        train_mask: false,
        jobs: 1,
        config: TrainConfig {
            anchor_every: 0,
            ..TrainConfig::default()
        },
        estimator_given: false,
        stages: Stages::default(),
    };
    let out = train::run_study(&ds, &opts, &mut train::Silent).unwrap();
    assert_eq!((out.completed, out.ran), (3, 3));

    let space = SearchSpace::new(train::param_names(false));
    let s = Study::open(&study, "obj_000008", &space, SamplerKind::Tpe, 1).unwrap();
    let settings = s.user_attrs()[train::SETTINGS_ATTR].as_str().unwrap();
    assert!(settings.contains("\"urdf_sha256\":\"sha256:"), "{settings}");
    let done: Vec<_> = s
        .trials()
        .iter()
        .filter(|t| t.state == TrialState::Complete)
        .collect();
    assert_eq!(done.len(), 3);
    for t in &done {
        let attrs = &t.user_attrs;
        // The drawer's joint is prismatic: metres, and no revolute mean.
        assert!(attrs.contains_key(train::ATTR_MEAN_JOINT_M), "{attrs:?}");
        assert!(!attrs.contains_key(train::ATTR_MEAN_JOINT_RAD), "{attrs:?}");
        let link = attrs[train::ATTR_ANCHOR_LINK].as_str().unwrap();
        assert!(["cabinet", "drawer"].contains(&link), "{attrs:?}");
        eprintln!(
            "trial {}: value {:?}, anchor {link}, mean_t_m {}, mean_joint_m {}, failed {}",
            t.number,
            t.value,
            attrs["mean_t_m"],
            attrs[train::ATTR_MEAN_JOINT_M],
            attrs[train::ATTR_FAILED_VIEWS]
        );
    }
    // Some trial estimated both views of the pair: its joint disagreement is a distance.
    assert!(
        done.iter().any(|t| t.user_attrs[train::ATTR_MEAN_JOINT_M]
            .as_f64()
            .is_some_and(|m| (0.0..=0.1).contains(&m))),
        "{:?}",
        done.iter().map(|t| &t.user_attrs).collect::<Vec<_>>()
    );
}
