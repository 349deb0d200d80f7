//! The BOP dataset layer: write → read round trips with the values a user relies on (depth in
//! mm, poses, intrinsics), deterministic bytes, and each malformed file refused with an error
//! naming the file and the field.

use glam::{Mat3, Vec3};
use partpose::dataset::{
    read_depth_png, read_keypoint, read_models_info, read_results_csv, read_scene_camera,
    read_scene_gt, scene_dir, write_depth_png, write_keypoint, write_models_info,
    write_results_csv, write_scene_camera, write_scene_gt, Dataset, DatasetError, DepthImage,
    Estimate, GtInstance, ImageId, Keypoint, MaskKind, ModelInfo, SceneCamera, Split,
};
use partpose::geometry::{rotation_error_rad, Pose};
use partpose::mesh::Bounds;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/dataset")
        .join(name)
}

fn rot(axis: Vec3, angle: f32) -> Mat3 {
    Mat3::from_axis_angle(axis.normalize(), angle)
}

fn cam_k() -> [f64; 9] {
    [20.0, 0.0, 3.5, 0.0, 21.0, 2.5, 0.0, 0.0, 1.0]
}

/// Asserts that `err`'s message names the file and the field.
fn assert_names(err: &DatasetError, file: &str, field: &str) {
    let msg = err.to_string();
    assert!(msg.contains(file), "`{msg}` does not name the file {file}");
    assert!(
        msg.contains(field),
        "`{msg}` does not name the field {field}"
    );
}

// ---------------------------------------------------------------------------------------------
// Round trips

#[test]
fn scene_camera_round_trip_and_bytes_are_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_camera.json");
    let world_from_camera = Pose::new(
        rot(Vec3::new(1.0, 2.0, 0.5), 2.3),
        Vec3::new(0.1, -0.25, 0.3),
    );
    let mut cams = BTreeMap::new();
    for im_id in [10, 2, 0] {
        cams.insert(
            im_id,
            SceneCamera {
                cam_k: [615.25, 0.0, 320.5, 0.0, 615.75, 240.125, 0.0, 0.0, 1.0],
                depth_scale: 0.1,
                world_from_camera: if im_id == 2 {
                    None
                } else {
                    Some(world_from_camera)
                },
            },
        );
    }
    write_scene_camera(&path, &cams).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    // BOP order: ids numerically, not as strings ("10" after "2").
    let (p0, p2, p10) = (
        text.find("\"0\"").unwrap(),
        text.find("\"2\"").unwrap(),
        text.find("\"10\"").unwrap(),
    );
    assert!(p0 < p2 && p2 < p10, "{text}");
    assert!(text.contains("\"depth_scale\": 0.1"), "{text}");
    assert!(text.contains("\"cam_K\": [615.25, 0, 320.5, 0, 615.75, 240.125, 0, 0, 1]"));

    let back = read_scene_camera(&path).unwrap();
    assert_eq!(back.keys().copied().collect::<Vec<_>>(), vec![0, 2, 10]);
    assert_eq!(back[&0].cam_k, cams[&0].cam_k);
    // cam_K carried as f32 (as Intrinsics holds it) is written short and reads back as that f32.
    let mut cams_f32 = BTreeMap::new();
    let mut k = cams[&0].clone();
    k.cam_k[0] = 612.4f32 as f64;
    cams_f32.insert(0, k);
    let short = dir.path().join("short.json");
    write_scene_camera(&short, &cams_f32).unwrap();
    assert!(std::fs::read_to_string(&short)
        .unwrap()
        .contains("[612.4, 0,"));
    assert_eq!(
        read_scene_camera(&short).unwrap()[&0].cam_k[0] as f32,
        612.4f32
    );
    assert_eq!(back[&0].depth_scale, 0.1);
    assert!(back[&2].world_from_camera.is_none());
    let w = back[&10].world_from_camera.unwrap();
    assert!(rotation_error_rad(&w.rotation, &world_from_camera.rotation) < 1e-5);
    assert!(w.translation.distance(world_from_camera.translation) < 1e-6);

    // The file stores world → camera, the translation in mm.
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let t_w2c_mm = world_from_camera.inverse().translation * 1000.0;
    for (i, want) in t_w2c_mm.to_array().iter().enumerate() {
        let got = json["0"]["cam_t_w2c"][i].as_f64().unwrap();
        assert!((got - *want as f64).abs() < 1e-3, "{got} mm vs {want} mm");
    }
    let a = std::fs::read(&path).unwrap();
    write_scene_camera(&path, &cams).unwrap();
    assert_eq!(a, std::fs::read(&path).unwrap(), "same input, same bytes");
}

#[test]
fn scene_gt_round_trip_keeps_order_poses_and_mm() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_gt.json");
    let a = Pose::new(
        rot(Vec3::new(0.3, -1.0, 0.2), 1.1),
        Vec3::new(0.012, -0.034, 0.3125),
    );
    let b = Pose::new(rot(Vec3::Z, -2.9), Vec3::new(-0.1, 0.0, 0.45));
    let mut gt = BTreeMap::new();
    gt.insert(
        3,
        vec![
            GtInstance {
                obj_id: 4,
                camera_from_object: a,
                joint_states: Default::default(),
            },
            GtInstance {
                obj_id: 1,
                camera_from_object: b,
                joint_states: Default::default(),
            },
        ],
    );
    gt.insert(1, vec![]);
    write_scene_gt(&path, &gt).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"cam_t_m2c\": [12, -34, 312.5]"), "{text}");
    // Shortest-round-trip text: the poses read back bit for bit.
    assert_eq!(read_scene_gt(&path).unwrap(), gt);
}

#[test]
fn models_info_is_millimetres_on_disk_and_metres_in_memory() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("models_info.json");
    let infos = vec![
        ModelInfo {
            obj_id: 12,
            diameter_m: 0.0781,
            bounds: Bounds {
                min: Vec3::new(-0.03, -0.02, -0.015),
                size: Vec3::new(0.06, 0.04, 0.03),
            },
        },
        ModelInfo {
            obj_id: 3,
            diameter_m: 0.2,
            bounds: Bounds {
                min: Vec3::new(-0.05, 0.0, 0.0),
                size: Vec3::new(0.1, 0.1, 0.12),
            },
        },
    ];
    write_models_info(&path, &infos).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.find("\"3\"").unwrap() < text.find("\"12\"").unwrap());
    assert!(
        text.contains(
            "\"12\": {\"diameter\": 78.1, \"min_x\": -30, \"min_y\": -20, \"min_z\": -15, \
             \"size_x\": 60, \"size_y\": 40, \"size_z\": 30}"
        ),
        "{text}"
    );
    let back = read_models_info(&path).unwrap();
    assert_eq!(back.keys().copied().collect::<Vec<_>>(), vec![3, 12]);
    for info in &infos {
        assert_eq!(&back[&info.obj_id], info, "bit-exact round trip");
    }
    let dup = vec![infos[0].clone(), infos[0].clone()];
    assert_names(
        &write_models_info(&path, &dup).unwrap_err(),
        "models_info.json",
        "12",
    );
}

#[test]
fn depth_png_at_a_tenth_of_a_millimetre_reads_back_exact_mm() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("depth/000000.png");
    let depth_m = vec![0.3125, 0.29873, 0.0, 6.5535, 0.25004, 1.0];
    let depth = DepthImage {
        width: 3,
        height: 2,
        depth_m,
    };
    write_depth_png(&path, &depth, 0.1).unwrap();

    let raw = image::open(&path).unwrap().into_luma16();
    assert_eq!(raw.as_raw(), &vec![3125u16, 2987, 0, 65535, 2500, 10000]);

    let back = read_depth_png(&path, 0.1).unwrap();
    assert_eq!((back.width, back.height), (3, 2));
    let mm: Vec<f32> = back.depth_m.iter().map(|z| z * 1000.0).collect();
    for (got, want) in mm.iter().zip([312.5, 298.7, 0.0, 6553.5, 250.0, 1000.0]) {
        assert!((got - want).abs() < 1e-3, "{got} mm, want {want} mm");
    }
    assert_eq!(back.depth_m[2], 0.0, "no reading stays exactly 0");

    // Same input, same bytes.
    let bytes = std::fs::read(&path).unwrap();
    write_depth_png(&path, &depth, 0.1).unwrap();
    assert_eq!(bytes, std::fs::read(&path).unwrap());

    // Beyond 16 bits is refused, not clamped (a clamp would read back as a plausible depth).
    let far = DepthImage {
        width: 1,
        height: 1,
        depth_m: vec![6.6],
    };
    let err = write_depth_png(&path, &far, 0.1).unwrap_err();
    assert!(err.to_string().contains("exceeds 16 bits"), "{err}");
    let nan = DepthImage {
        width: 1,
        height: 1,
        depth_m: vec![f32::NAN],
    };
    assert!(write_depth_png(&path, &nan, 0.1).is_err());
    assert_names(
        &write_depth_png(&path, &depth, 0.0).unwrap_err(),
        "000000.png",
        "depth_scale",
    );
    assert_names(
        &read_depth_png(&path, -1.0).unwrap_err(),
        "000000.png",
        "depth_scale",
    );

    // An 8-bit PNG is not a depth image.
    let eight = dir.path().join("eight.png");
    image::GrayImage::new(2, 2).save(&eight).unwrap();
    let err = read_depth_png(&eight, 0.1).unwrap_err();
    assert!(err.to_string().contains("16-bit") && err.to_string().contains("eight.png"));
}

#[test]
fn keypoint_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("keypoint.json");
    let kp = Keypoint {
        obj_id: 7,
        uv: [321.5, 17.25],
    };
    write_keypoint(&path, &kp).unwrap();
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        "{\"obj_id\": 7, \"uv\": [321.5, 17.25]}\n"
    );
    assert_eq!(read_keypoint(&path).unwrap(), kp);
}

#[test]
fn results_csv_round_trip_and_bad_line_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.csv");
    let est = vec![
        Estimate {
            scene_id: 1,
            im_id: 26,
            obj_id: 3,
            score: 0.875,
            camera_from_object: Pose::new(
                rot(Vec3::new(1.0, 1.0, 0.0), 0.7),
                Vec3::new(0.01, -0.02, 0.3),
            ),
            time_s: 0.25,
        },
        Estimate {
            scene_id: 2,
            im_id: 0,
            obj_id: 3,
            score: 0.5,
            camera_from_object: Pose::IDENTITY,
            time_s: 0.25,
        },
    ];
    write_results_csv(&path, &est).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "scene_id,im_id,obj_id,score,R,t,time");
    assert_eq!(lines[2], "2,0,3,0.5,1 0 0 0 1 0 0 0 1,0 0 0,0.25");
    assert!(lines[1].contains(",10 -20 300,"), "t in mm: {}", lines[1]);
    // Every number is written as the shortest text of its f32: the rows read back bit for bit.
    assert_eq!(read_results_csv(&path).unwrap(), est);

    // Line 3 has an 8-number R.
    std::fs::write(
        &path,
        "scene_id,im_id,obj_id,score,R,t,time\n1,0,1,0.9,1 0 0 0 1 0 0 0 1,0 0 300,0.1\n\
         1,1,1,0.9,1 0 0 0 1 0 0 0,0 0 300,0.1\n",
    )
    .unwrap();
    let err = read_results_csv(&path).unwrap_err();
    assert!(matches!(err, DatasetError::Csv { line: 3, .. }), "{err:?}");
    assert_names(&err, "results.csv", "column `R`");
    assert!(err.to_string().contains("line 3"));

    std::fs::write(
        &path,
        "scene_id,im_id,obj_id,score,R,t,time\n1,x,1,0.9,1 0 0 0 1 0 0 0 1,0 0 300,0.1\n",
    )
    .unwrap();
    assert_names(
        &read_results_csv(&path).unwrap_err(),
        "results.csv",
        "column `im_id`",
    );
    std::fs::write(
        &path,
        "scene_id,im_id,obj_id,score,R,t,time\n1,0,1,0.9,2 0 0 0 1 0 0 0 1,0 0 300,0.1\n",
    )
    .unwrap();
    let err = read_results_csv(&path).unwrap_err();
    assert!(err.to_string().contains("not a rotation") && err.to_string().contains("line 2"));
    std::fs::write(&path, "scene,im,obj\n").unwrap();
    assert_names(
        &read_results_csv(&path).unwrap_err(),
        "results.csv",
        "header",
    );
}

#[test]
fn bop_toolkit_style_files_load() {
    let path = fixture("bop_scene_camera.json");
    // Entry 10 has no depth_scale: an error naming the entry, not a guessed 1.0 ...
    assert_names(
        &read_scene_camera(&path).unwrap_err(),
        "bop_scene_camera.json",
        "`10.depth_scale`",
    );
    let entries = partpose::dataset::read_scene_camera_entries(&path, None).unwrap();
    assert!(entries[&0].is_ok() && entries[&2].is_ok() && entries[&10].is_err());
    // ... unless the user states it, and the stated value never overrides an entry's own.
    let cams: std::collections::BTreeMap<u32, _> =
        partpose::dataset::read_scene_camera_entries(&path, Some(0.5))
            .unwrap()
            .into_iter()
            .map(|(k, v)| (k, v.unwrap()))
            .collect();
    assert_eq!(cams.keys().copied().collect::<Vec<_>>(), vec![0, 2, 10]);
    assert_eq!(cams[&0].depth_scale, 0.1);
    assert_eq!(cams[&10].depth_scale, 0.5);
    assert_eq!(cams[&0].cam_k[4], 573.57043);
    assert!(cams[&2].world_from_camera.is_none());
    // world_from_camera is the inverse of the file's w2c: its translation is -Rᵀt.
    let w = cams[&0].world_from_camera.unwrap();
    let t_w2c = Vec3::new(12.345678, -40.5, 812.25) / 1000.0;
    let w2c = w.inverse();
    assert!(w2c.translation.distance(t_w2c) < 1e-6);
    let row0 = w2c.rotation.row(0);
    assert!((row0 - Vec3::new(0.73068165, -0.13012275, -0.67020325)).length() < 1e-6);
    // The camera centre in world coordinates maps to the camera origin.
    assert!(w2c.transform_point(w.translation).length() < 1e-6);

    let gt = read_scene_gt(&fixture("bop_scene_gt.json")).unwrap();
    assert_eq!(gt[&0].len(), 2);
    assert_eq!(gt[&0][1].obj_id, 5);
    assert!(gt[&2].is_empty());
    let t = gt[&0][0].camera_from_object.translation;
    assert!((t - Vec3::new(-0.10535775, -0.11752306, 1.0148793)).length() < 1e-6);
}

// ---------------------------------------------------------------------------------------------
// Malformed files

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

#[test]
fn bad_json_names_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_camera.json");
    write(
        &path,
        "{\n  \"0\": {\"cam_K\": [1, 0, 0, 0, 1, 0, 0, 0, 1]\n  \"1\": {}\n}\n",
    );
    let err = read_scene_camera(&path).unwrap_err();
    assert!(matches!(err, DatasetError::Json { line: 3, .. }), "{err:?}");
    assert_names(&err, "scene_camera.json", "line 3, column");
}

#[test]
fn cam_k_missing_or_wrong_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_camera.json");
    write(&path, "{\"0\": {\"depth_scale\": 0.1}}");
    assert_names(
        &read_scene_camera(&path).unwrap_err(),
        "scene_camera.json",
        "`0.cam_K`",
    );
    write(&path, "{\"4\": {\"cam_K\": [1, 0, 0, 0, 1, 0, 0, 0]}}");
    let err = read_scene_camera(&path).unwrap_err();
    assert_names(&err, "scene_camera.json", "`4.cam_K`");
    assert!(err.to_string().contains("expected 9 numbers, got 8"));
    write(
        &path,
        "{\"4\": {\"cam_K\": [1, 0, 0, 0, \"a\", 0, 0, 0, 1]}}",
    );
    assert_names(
        &read_scene_camera(&path).unwrap_err(),
        "scene_camera.json",
        "`4.cam_K`",
    );
    write(&path, "{\"4\": {\"cam_K\": [0, 0, 0, 0, 1, 0, 0, 0, 1]}}");
    assert_names(
        &read_scene_camera(&path).unwrap_err(),
        "scene_camera.json",
        "`4.cam_K`",
    );
}

#[test]
fn depth_scale_zero_or_negative_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_camera.json");
    for scale in ["0", "-0.1"] {
        write(
            &path,
            &format!(
                "{{\"0\": {{\"cam_K\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"depth_scale\": {scale}}}}}"
            ),
        );
        assert_names(
            &read_scene_camera(&path).unwrap_err(),
            "scene_camera.json",
            "`0.depth_scale`",
        );
    }
}

#[test]
fn a_matrix_that_is_not_a_rotation_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_gt.json");
    // Scaled by 1.01: orthogonal columns, wrong length.
    write(
        &path,
        "{\"0\": [{\"cam_R_m2c\": [1.01, 0, 0, 0, 1.01, 0, 0, 0, 1.01], \"cam_t_m2c\": [0, 0, 300], \"obj_id\": 1}]}",
    );
    let err = read_scene_gt(&path).unwrap_err();
    assert_names(&err, "scene_gt.json", "`0[0].cam_R_m2c`");
    assert!(err.to_string().contains("not a rotation"));
    // A reflection (det = -1).
    let cams = dir.path().join("scene_camera.json");
    write(
        &cams,
        "{\"0\": {\"cam_K\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_R_w2c\": [-1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_t_w2c\": [0, 0, 0]}}",
    );
    assert_names(
        &read_scene_camera(&cams).unwrap_err(),
        "scene_camera.json",
        "`0.cam_R_w2c`",
    );
    // Six digits, as BOP files carry, are accepted.
    write(
        &path,
        "{\"0\": [{\"cam_R_m2c\": [0.707107, -0.707107, 0, 0.707107, 0.707107, 0, 0, 0, 1], \"cam_t_m2c\": [0, 0, 300], \"obj_id\": 1}]}",
    );
    assert!(read_scene_gt(&path).is_ok());
}

#[test]
fn wrong_length_translation_or_missing_half_of_a_pose_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_gt.json");
    write(
        &path,
        "{\"5\": [{\"cam_R_m2c\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_t_m2c\": [0, 300], \"obj_id\": 1}]}",
    );
    let err = read_scene_gt(&path).unwrap_err();
    assert_names(&err, "scene_gt.json", "`5[0].cam_t_m2c`");
    assert!(err.to_string().contains("expected 3 numbers, got 2"));
    write(
        &path,
        "{\"5\": [{\"cam_R_m2c\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_t_m2c\": [0, 0, 300]}]}",
    );
    assert_names(
        &read_scene_gt(&path).unwrap_err(),
        "scene_gt.json",
        "`5[0].obj_id`",
    );
    let cams = dir.path().join("scene_camera.json");
    write(&cams, "{\"0\": {\"cam_K\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_R_w2c\": [1, 0, 0, 0, 1, 0, 0, 0, 1]}}");
    assert_names(
        &read_scene_camera(&cams).unwrap_err(),
        "scene_camera.json",
        "`0.cam_t_w2c`",
    );
    write(&cams, "{\"x1\": {\"cam_K\": [1, 0, 0, 0, 1, 0, 0, 0, 1]}}");
    assert_names(
        &read_scene_camera(&cams).unwrap_err(),
        "scene_camera.json",
        "`x1`",
    );
}

// ---------------------------------------------------------------------------------------------
// A whole dataset

const W: u32 = 8;
const H: u32 = 6;

/// A 60 × 40 × 30 mm box centred on the origin, ASCII PLY in millimetres (12 triangles).
fn box_ply() -> String {
    let mut s = String::from(
        "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\n\
         property float z\nelement face 12\nproperty list uchar int vertex_indices\nend_header\n",
    );
    for i in 0..8 {
        let x = if i & 1 == 0 { -30.0 } else { 30.0 };
        let y = if i & 2 == 0 { -20.0 } else { 20.0 };
        let z = if i & 4 == 0 { -15.0 } else { 15.0 };
        s.push_str(&format!("{x} {y} {z}\n"));
    }
    for f in [
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ] {
        s.push_str(&format!("3 {} {} {}\n", f[0], f[1], f[2]));
    }
    s
}

/// A valid dataset: object 1, test scene 1 with images 0 and 3 (gt + both masks), train
/// scene 2 with image 0 (no gt).
fn build_dataset(root: &Path) {
    write_models_info(
        &root.join("models/models_info.json"),
        &[ModelInfo {
            obj_id: 1,
            diameter_m: 0.0781025,
            bounds: Bounds {
                min: Vec3::new(-0.03, -0.02, -0.015),
                size: Vec3::new(0.06, 0.04, 0.03),
            },
        }],
    )
    .unwrap();
    write(&root.join("models/obj_000001.ply"), &box_ply());
    let refdir = root.join("reference/obj_000001");
    std::fs::create_dir_all(&refdir).unwrap();
    image::RgbImage::from_pixel(16, 12, image::Rgb([200, 10, 10]))
        .save(refdir.join("rgb.png"))
        .unwrap();
    write_keypoint(
        &refdir.join("keypoint.json"),
        &Keypoint {
            obj_id: 1,
            uv: [8.0, 6.0],
        },
    )
    .unwrap();

    let camera_from_object = Pose::new(rot(Vec3::X, 0.4), Vec3::new(0.0, 0.0, 0.3));
    for (split, scene, ims) in [(Split::Test, 1, vec![3, 0]), (Split::Train, 2, vec![0])] {
        let dir = scene_dir(root, split, scene);
        let mut cams = BTreeMap::new();
        let mut gt = BTreeMap::new();
        for &im in &ims {
            cams.insert(
                im,
                SceneCamera {
                    cam_k: cam_k(),
                    depth_scale: 0.1,
                    world_from_camera: Some(Pose::IDENTITY),
                },
            );
            gt.insert(
                im,
                vec![GtInstance {
                    obj_id: 1,
                    camera_from_object,
                    joint_states: Default::default(),
                }],
            );
            std::fs::create_dir_all(dir.join("rgb")).unwrap();
            image::RgbImage::from_pixel(W, H, image::Rgb([im as u8, 50, 60]))
                .save(dir.join("rgb").join(format!("{im:06}.png")))
                .unwrap();
            let mut depth_m = vec![0.0; (W * H) as usize];
            depth_m[(W + 2) as usize] = 0.28737;
            depth_m[5] = 0.3;
            write_depth_png(
                &dir.join("depth").join(format!("{im:06}.png")),
                &DepthImage {
                    width: W,
                    height: H,
                    depth_m,
                },
                0.1,
            )
            .unwrap();
            if split == Split::Test {
                for kind in ["mask_visib", "mask_rigid"] {
                    let p = dir.join(kind).join(format!("{im:06}_000000.png"));
                    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
                    let mut m = image::GrayImage::new(W, H);
                    m.put_pixel(2, 1, image::Luma([255]));
                    m.save(p).unwrap();
                }
            }
        }
        write_scene_camera(&dir.join("scene_camera.json"), &cams).unwrap();
        if split == Split::Test {
            write_scene_gt(&dir.join("scene_gt.json"), &gt).unwrap();
        }
    }
}

fn test_image(im_id: u32) -> ImageId {
    ImageId {
        split: Split::Test,
        scene_id: 1,
        im_id,
    }
}

#[test]
fn a_valid_dataset_opens_with_no_problems() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    build_dataset(root);
    let ds = Dataset::open(root).unwrap();
    assert_eq!(
        ds.problems(partpose::dataset::CheckDepth::Full),
        Vec::<partpose::dataset::Problem>::new()
    );
    assert_eq!(ds.models().keys().copied().collect::<Vec<_>>(), vec![1]);
    assert_eq!(
        ds.model_path(1).unwrap(),
        root.join("models/obj_000001.ply")
    );
    assert!(ds
        .model_path(2)
        .unwrap_err()
        .to_string()
        .contains("obj_000002"));
    assert_eq!(ds.scenes(Split::Test), vec![1]);
    assert_eq!(ds.scenes(Split::Train), vec![2]);
    assert_eq!(
        ds.images(Split::Test, None).unwrap(),
        vec![test_image(0), test_image(3)]
    );
    assert_eq!(ds.images(Split::Train, Some(2)).unwrap().len(), 1);

    let k = ds.intrinsics(test_image(3)).unwrap();
    assert_eq!(
        (k.fx, k.fy, k.cx, k.cy, k.width, k.height),
        (20.0, 21.0, 3.5, 2.5, W, H)
    );
    let depth = ds.load_depth(test_image(3)).unwrap();
    // 287.37 mm is stored as 2874 tenths → 287.4 mm.
    assert!((depth.depth_m[(W + 2) as usize] * 1000.0 - 287.4).abs() < 1e-3);
    assert!((depth.depth_m[5] * 1000.0 - 300.0).abs() < 1e-3);
    assert_eq!(depth.depth_m[0], 0.0);
    assert_eq!(
        ds.load_rgb(test_image(3)).unwrap().get_pixel(0, 0).0,
        [3, 50, 60]
    );
    let mask = ds.load_mask(test_image(0), MaskKind::Rigid, 0).unwrap();
    assert_eq!(
        (mask.get_pixel(2, 1).0[0], mask.get_pixel(0, 0).0[0]),
        (255, 0)
    );
    let gt = ds.scene_gt(Split::Test, 1).unwrap().unwrap();
    assert_eq!(gt[&3][0].obj_id, 1);
    assert!(ds.scene_gt(Split::Train, 2).unwrap().is_none());
    let (rgb, kp) = ds.reference(1).unwrap();
    assert_eq!((rgb.width(), kp.uv), (16, [8.0, 6.0]));
}

#[test]
fn missing_models_info_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("test")).unwrap();
    let err = Dataset::open(dir.path()).unwrap_err();
    assert_names(&err, "models_info.json", "missing");
}

#[test]
fn gt_obj_id_without_a_model_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    build_dataset(dir.path());
    let gt_path = scene_dir(dir.path(), Split::Test, 1).join("scene_gt.json");
    let mut gt = read_scene_gt(&gt_path).unwrap();
    gt.get_mut(&3).unwrap()[0].obj_id = 9;
    write_scene_gt(&gt_path, &gt).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let err = ds.scene_gt(Split::Test, 1).unwrap_err();
    assert_names(&err, "scene_gt.json", "`3[0].obj_id`");
    assert!(err.to_string().contains("object 9 has no model"));
    let problems = ds.problems(partpose::dataset::CheckDepth::Full);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].text.contains("3[0].obj_id"));
}

#[test]
fn depth_size_not_matching_rgb_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    build_dataset(dir.path());
    let depth_path = scene_dir(dir.path(), Split::Test, 1).join("depth/000000.png");
    write_depth_png(
        &depth_path,
        &DepthImage {
            width: W,
            height: H + 1,
            depth_m: vec![0.3; (W * (H + 1)) as usize],
        },
        0.1,
    )
    .unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let err = ds.load_depth(test_image(0)).unwrap_err();
    assert_names(
        &err,
        "depth/000000.png",
        "size 8x7 differs from the rgb image's 8x6",
    );
    assert!(ds.load_depth(test_image(3)).is_ok());
    let problems = ds.problems(partpose::dataset::CheckDepth::Full);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].text.contains("depth/000000.png") && problems[0].text.contains("8x7"));
}

#[test]
fn problems_lists_every_broken_file() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    build_dataset(root);
    let test1 = scene_dir(root, Split::Test, 1);
    std::fs::remove_file(test1.join("rgb/000003.png")).unwrap();
    std::fs::remove_file(test1.join("mask_visib/000000_000000.png")).unwrap();
    write(
        &root.join("reference/obj_000001/keypoint.json"),
        "{\"obj_id\": 1, \"uv\": [16.0, 3.0]}",
    );
    write(
        &scene_dir(root, Split::Train, 2).join("scene_camera.json"),
        "{\"0\": {\"cam_K\": [1, 0]}}",
    );
    std::fs::create_dir_all(root.join("test/notes")).unwrap();
    let ds = Dataset::open(root).unwrap();
    let problems = ds.problems(partpose::dataset::CheckDepth::Full);
    let expect = [
        ("keypoint.json", "`uv`"),
        ("test/notes", "6-digit scene id"),
        ("mask_visib/000000_000000.png", "missing"),
        ("rgb/000003.png", "missing"),
        ("train/000002/scene_camera.json", "`0.cam_K`"),
    ];
    assert_eq!(problems.len(), expect.len(), "{problems:#?}");
    for (file, field) in expect {
        assert!(
            problems
                .iter()
                .any(|p| p.text.contains(file) && p.text.contains(field)),
            "no problem names {file} and {field}: {problems:#?}"
        );
    }
}

#[test]
fn info_prints_objects_scenes_and_problems() {
    let dir = tempfile::tempdir().unwrap();
    build_dataset(dir.path());
    let out = assert_cmd::Command::cargo_bin("partpose")
        .unwrap()
        .args(["info", "--dataset"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let obj_line = stdout
        .lines()
        .find(|l| l.contains("obj_000001.ply"))
        .unwrap_or("");
    assert!(obj_line.contains(" 12 "), "12 triangles: {stdout}");
    assert!(
        obj_line.contains("60.00 x 40.00 x 30.00") && obj_line.contains("78.10"),
        "{stdout}"
    );
    assert!(
        stdout.contains("train: 1 scenes, 1 images (2: 1)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("test: 1 scenes, 2 images (1: 2)"),
        "{stdout}"
    );
    assert!(stdout.contains("problems: 0"), "{stdout}");

    std::fs::remove_file(scene_dir(dir.path(), Split::Test, 1).join("depth/000003.png")).unwrap();
    let out = assert_cmd::Command::cargo_bin("partpose")
        .unwrap()
        .args(["info", "--dataset"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "problems make `info` exit non-zero");
    assert!(stdout.contains("problems: 1"), "{stdout}");
    assert!(stdout.contains("depth/000003.png"), "{stdout}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("1 problem(s)"));
}
