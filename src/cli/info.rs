//! `partpose info --dataset DIR`: the dataset's objects (id, triangles, bounding box and
//! diameter in mm), its scenes and image counts per split, and every problem a full check
//! finds. Exits non-zero when there are problems, so that scripts and CI can use it as a
//! validator; the problems and their count are printed first either way.

use super::DatasetArgs;
use crate::dataset::{CheckDepth, Split};
use crate::mesh::Mesh;
use std::collections::BTreeMap;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// Read only image headers (size and colour type), as a fast first pass; by default every
    /// image is decoded, so a truncated PNG is found.
    #[arg(long)]
    pub quick: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;

    println!("dataset: {}", ds.root.display());
    println!("objects: {}", ds.models().len());
    println!(
        "  {:>6}  {:>9}  {:>26}  {:>11}  mesh",
        "obj_id", "triangles", "bbox size mm (x, y, z)", "diameter mm"
    );
    for (&obj_id, info) in ds.models() {
        let size_mm = info.bounds.size * 1000.0;
        // Problems with the mesh (missing, unreadable, another unit) are in the list below.
        let (triangles, mesh_name) = match ds.model_path(obj_id) {
            Ok(path) => (
                Mesh::load(&path).map_or("?".to_string(), |m| m.triangles.len().to_string()),
                path.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            ),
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

    let depth = if args.quick {
        CheckDepth::Quick
    } else {
        CheckDepth::Full
    };
    let problems = ds.problems(depth);
    let mut by_kind: BTreeMap<&str, usize> = BTreeMap::new();
    for p in &problems {
        *by_kind.entry(p.kind).or_default() += 1;
    }
    let kinds: Vec<String> = by_kind.iter().map(|(k, n)| format!("{n} {k}")).collect();
    println!(
        "problems: {}{} ({} check)",
        problems.len(),
        if kinds.is_empty() {
            String::new()
        } else {
            format!(": {}", kinds.join(", "))
        },
        if args.quick { "header-only" } else { "full" }
    );
    for p in &problems {
        println!("  - [{}] {p}", p.kind);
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
