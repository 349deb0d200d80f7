//! `partpose info --dataset DIR`: the dataset's objects (id, triangles, bounding box and
//! diameter in mm), its scenes and image counts per split, and every problem a full check
//! finds. Exits non-zero when there are problems, so that scripts and CI can use it as a
//! validator; the problems and their count are printed first either way.

use crate::dataset::{Dataset, Split};
use crate::mesh::Mesh;
use anyhow::Context as _;
use std::path::PathBuf;

/// How far (mm) a mesh's own bounds may be from its models_info.json entry. models_info carries
/// a few digits of mm; anything beyond a millimetre means the two describe different meshes.
const BOUNDS_TOLERANCE_MM: f32 = 1.0;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (BOP layout: models/, reference/, train/, test/).
    #[arg(long)]
    pub dataset: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)
        .with_context(|| format!("opening dataset {}", args.dataset.display()))?;
    let mut problems = Vec::new();

    println!("dataset: {}", ds.root.display());
    println!("objects: {}", ds.models().len());
    println!(
        "  {:>6}  {:>9}  {:>26}  {:>11}  mesh",
        "obj_id", "triangles", "bbox size mm (x, y, z)", "diameter mm"
    );
    for (&obj_id, info) in ds.models() {
        let size_mm = info.bounds.size * 1000.0;
        let (triangles, mesh_name) = match ds.model_path(obj_id) {
            Ok(path) => {
                let name = path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                match Mesh::load(&path) {
                    Ok(mesh) => {
                        let b = mesh.bounds();
                        let off_mm = ((b.min - info.bounds.min).abs().max_element())
                            .max((b.size - info.bounds.size).abs().max_element())
                            * 1000.0;
                        if off_mm.is_nan() || off_mm > BOUNDS_TOLERANCE_MM {
                            problems.push(format!(
                                "object {obj_id}: the mesh's bounds differ from models_info.json \
                                 by {off_mm:.2} mm: {}",
                                path.display()
                            ));
                        }
                        (mesh.triangles.len().to_string(), name)
                    }
                    Err(e) => {
                        problems.push(format!("object {obj_id}: {e}"));
                        ("?".to_string(), name)
                    }
                }
            }
            // Reported by `problems()` below.
            Err(_) => ("-".to_string(), "(missing)".to_string()),
        };
        println!(
            "  {:>6}  {:>9}  {:>26}  {:>11.2}  {}",
            obj_id,
            triangles,
            format!("{:.2} x {:.2} x {:.2}", size_mm.x, size_mm.y, size_mm.z),
            info.diameter_m * 1000.0,
            mesh_name
        );
    }

    for split in [Split::Train, Split::Test] {
        let scenes = ds.scenes(split);
        let mut counts = Vec::new();
        let mut total = 0usize;
        for &scene in &scenes {
            match ds.images(split, Some(scene)) {
                Ok(ims) => {
                    total += ims.len();
                    counts.push(format!("{scene}: {}", ims.len()));
                }
                // Reported by `problems()` below.
                Err(_) => counts.push(format!("{scene}: ?")),
            }
        }
        println!(
            "{}: {} scenes, {} images{}",
            split.dir_name(),
            scenes.len(),
            total,
            if counts.is_empty() {
                String::new()
            } else {
                format!(" ({})", counts.join(", "))
            }
        );
    }

    problems.extend(ds.problems());
    println!("problems: {}", problems.len());
    for p in &problems {
        println!("  - {p}");
    }
    if !problems.is_empty() {
        anyhow::bail!(
            "{} problem(s) found in {}",
            problems.len(),
            ds.root.display()
        );
    }
    Ok(())
}
