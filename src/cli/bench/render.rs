//! `partpose bench render`: renderer throughput on meshes of known triangle counts.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use glam::{Mat3, Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::geometry::{Intrinsics, Pose};
use crate::mesh::{write_ply, Mesh};
use crate::render::{
    BackFaceCulling, DepthMethod, GpuMesh, ProfileStage, RenderConfig, RenderOptions, Renderer,
    Renders, View,
};

/// Mesh sizes of the render bench: (name, longitude segments, latitude rings). Triangles are
/// 2 · segments · (rings − 1): 2048, 5000 and 16 200 (the pose estimator's coarse and fine
/// meshes are ~2k and ~5k).
const BENCH_MESHES: [(&str, usize, usize); 3] = [
    ("bumpy_2k", 32, 33),
    ("bumpy_5k", 50, 51),
    ("bumpy_16k", 90, 91),
];
/// Colour pixels of the two paths within this many levels (every channel) count as agreeing.
const COLOR_AGREEMENT_LEVELS: u8 = 2;
/// Depths of the host and compute paths within this many metres count as agreeing (float
/// rounding is ~µm at these distances; a pixel centre on an edge may see another surface).
const HOST_DEPTH_AGREEMENT_M: f32 = 1e-4;
/// Mean radius of the bench meshes (metres): a 10 cm object, as the demo objects are.
const BENCH_RADIUS_M: f32 = 0.05;
/// Camera distance (metres) and its spread, as in the demo captures.
const BENCH_DISTANCE_M: f32 = 0.3;
const BENCH_DISTANCE_SPREAD_M: f32 = 0.02;
const BENCH_OFFSET_SPREAD_M: f32 = 0.01;
/// Focal length for a 128 px tile; scaled with `--size` so the object fills most of a tile.
const BENCH_FOCAL_PX_AT_128: f32 = 280.0;

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Views (tiles) per call.
    #[arg(long, default_value_t = 252)]
    pub tiles: usize,
    /// Tile side in pixels.
    #[arg(long, default_value_t = 128)]
    pub size: u32,
    /// Warm calls timed per measurement (the median is reported).
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    /// Seed of the random poses.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Also write the meshes (binary PLY, mm) and the poses/intrinsics (poses.json) here, for
    /// benches/render_vs_open3d.py.
    #[arg(long)]
    pub export_meshes: Option<PathBuf>,
    /// Never cull back faces (by default they are culled for closed meshes, as these are).
    #[arg(long)]
    pub no_cull: bool,
    /// Only these meshes (bumpy_2k, bumpy_5k, bumpy_16k; repeatable). Default: all.
    #[arg(long = "mesh")]
    pub meshes: Vec<String>,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct RenderReport {
    adapter: String,
    lp_num_threads: Option<String>,
    tiles: usize,
    size: u32,
    iterations: usize,
    cull_back_faces: bool,
    renderer_new_ms: f64,
    meshes: Vec<MeshReport>,
}

#[derive(Serialize)]
struct MeshReport {
    name: String,
    triangles: usize,
    upload_ms: f64,
    /// First depth-only call (atlas and staging buffer allocated in it).
    first_ms: f64,
    /// Median warm depth-only call.
    warm_ms: f64,
    tiles_per_s: f64,
    /// Medians of the profiling stages: draw only, draw + copy to staging.
    draw_only_ms: f64,
    draw_copy_ms: f64,
    /// Median of the split inside full warm calls.
    record_ms: f64,
    device_ms: f64,
    readback_ms: f64,
    /// Median warm call with colour, on the path a default renderer takes here.
    color_warm_ms: f64,
    color_tiles_per_s: f64,
    /// The paths a default renderer takes here for depth-only and colour calls: "host" (CPU
    /// adapters), "compute" or "raster".
    depth_method: String,
    color_method: String,
    /// Median warm colour call on each path (renderers forced to it).
    color_raster_ms: f64,
    color_compute_ms: f64,
    color_host_ms: f64,
    /// Mean process CPU time (all threads, lavapipe's included) per warm colour call on each
    /// path; steadier than wall time when other work shares the machine. NaN where
    /// /proc/self/stat cannot be read.
    color_raster_cpu_ms: f64,
    color_compute_cpu_ms: f64,
    color_host_cpu_ms: f64,
    /// Fraction of pixels covered on both paths whose colours agree within
    /// `COLOR_AGREEMENT_LEVELS`: raster against compute, host against compute.
    color_agreement: f64,
    color_host_agreement: f64,
    /// Host against compute (colour calls): the fraction of pixels covered on both whose
    /// depths agree within `HOST_DEPTH_AGREEMENT_M`, and of pixels whose coverage agrees.
    host_depth_agreement: f64,
    host_mask_agreement: f64,
    /// Sanity figures a cross-check can compare: covered pixels over all tiles, their mean z.
    covered_px: usize,
    mean_depth_m: f64,
}

#[derive(Serialize)]
struct PosesFile<'a> {
    intrinsics: Intrinsics,
    /// camera_from_object per tile: row-major rotation and translation in metres.
    poses: Vec<PoseRecord>,
    meshes: Vec<&'a str>,
}

#[derive(Serialize)]
struct PoseRecord {
    r: [f32; 9],
    t_m: [f32; 3],
}

/// A closed, consistently wound (counter-clockwise from outside) bumpy sphere with per-vertex
/// colours: a stand-in for a scanned object with curvature everywhere.
pub fn bumpy_sphere(segments: usize, rings: usize, radius_m: f32) -> Mesh {
    let mut m = Mesh::default();
    let point = |theta: f32, phi: f32| {
        let dir = Vec3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        );
        let bump = 1.0 + 0.12 * (5.0 * theta).sin() * (4.0 * phi).cos() + 0.05 * (9.0 * phi).sin();
        (dir * radius_m * bump, dir * 0.5 + Vec3::splat(0.5))
    };
    let push = |m: &mut Mesh, theta: f32, phi: f32| {
        let (p, c) = point(theta, phi);
        m.positions.push(p);
        m.colors.push(c);
    };
    push(&mut m, 0.0, 0.0);
    for i in 1..rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segments {
            push(
                &mut m,
                theta,
                std::f32::consts::TAU * j as f32 / segments as f32,
            );
        }
    }
    push(&mut m, std::f32::consts::PI, 0.0);
    let south = (m.positions.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
    for j in 0..segments {
        m.triangles.push([0, ring(1, j), ring(1, j + 1)]);
        m.triangles
            .push([south, ring(rings - 1, j + 1), ring(rings - 1, j)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            let (a, b) = (ring(i, j), ring(i, j + 1));
            let (c, d) = (ring(i + 1, j), ring(i + 1, j + 1));
            m.triangles.push([a, c, b]);
            m.triangles.push([b, c, d]);
        }
    }
    m.compute_normals();
    m
}

fn random_rotation(rng: &mut ChaCha8Rng) -> Mat3 {
    // Shoemake's uniform quaternion.
    let (u1, u2, u3): (f32, f32, f32) = (rng.random(), rng.random(), rng.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let tau = std::f32::consts::TAU;
    let q = Quat::from_xyzw(
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
        b * (tau * u3).cos(),
    );
    Mat3::from_quat(q.normalize())
}

fn bench_views(tiles: usize, size: u32, seed: u64) -> Vec<View> {
    let f = BENCH_FOCAL_PX_AT_128 * size as f32 / 128.0;
    let c = (size as f32 - 1.0) / 2.0;
    let k = Intrinsics::new(f, f, c, c, size, size);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..tiles)
        .map(|_| {
            let rotation = random_rotation(&mut rng);
            let s = BENCH_OFFSET_SPREAD_M;
            let d = BENCH_DISTANCE_SPREAD_M;
            let t = Vec3::new(
                rng.random_range(-s..s),
                rng.random_range(-s..s),
                BENCH_DISTANCE_M + rng.random_range(-d..d),
            );
            View {
                camera_from_object: Pose::new(rotation, t),
                intrinsics: k,
            }
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn export(dir: &Path, meshes: &[(&str, Mesh)], views: &[View]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (name, mesh) in meshes {
        let path = dir.join(format!("{name}.ply"));
        write_ply(&path, mesh).with_context(|| format!("writing {}", path.display()))?;
    }
    let poses = views
        .iter()
        .map(|v| {
            let r = v.camera_from_object.rotation;
            let rows = [r.row(0), r.row(1), r.row(2)];
            PoseRecord {
                r: std::array::from_fn(|i| rows[i / 3][i % 3]),
                t_m: v.camera_from_object.translation.to_array(),
            }
        })
        .collect();
    let file = PosesFile {
        intrinsics: views
            .first()
            .map(|v| v.intrinsics)
            .unwrap_or(Intrinsics::new(1.0, 1.0, 0.0, 0.0, 0, 0)),
        poses,
        meshes: meshes.iter().map(|(n, _)| *n).collect(),
    };
    let path = dir.join("poses.json");
    std::fs::write(&path, serde_json::to_string_pretty(&file)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

pub fn run_render(args: RenderArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.tiles > 0 && args.size > 0,
        "--tiles and --size must be positive"
    );
    let iterations = args.iterations.max(1);
    let views = bench_views(args.tiles, args.size, args.seed);
    for name in &args.meshes {
        anyhow::ensure!(
            BENCH_MESHES.iter().any(|m| m.0 == name),
            "--mesh {name}: not one of {:?}",
            BENCH_MESHES.map(|m| m.0)
        );
    }
    let meshes: Vec<(&str, Mesh)> = BENCH_MESHES
        .iter()
        .filter(|m| args.meshes.is_empty() || args.meshes.iter().any(|n| n == m.0))
        .map(|&(name, seg, rings)| (name, bumpy_sphere(seg, rings, BENCH_RADIUS_M)))
        .collect();
    if let Some(dir) = &args.export_meshes {
        export(dir, &meshes, &views)?;
    }

    let t0 = Instant::now();
    let config = RenderConfig {
        cull_back_faces: if args.no_cull {
            BackFaceCulling::Never
        } else {
            BackFaceCulling::Auto
        },
        ..RenderConfig::default()
    };
    let mut renderer = Renderer::new(config.clone()).context("opening the renderer")?;
    let renderer_new_ms = t0.elapsed().as_secs_f64() * 1e3;
    // Colour on each path, whichever the default renderer would take.
    let forced = |method| {
        Renderer::new(RenderConfig {
            depth_method: method,
            color_method: method,
            ..config.clone()
        })
        .with_context(|| format!("opening a renderer forced to {method:?}"))
    };
    let mut raster_renderer = forced(DepthMethod::Raster)?;
    let mut compute_renderer = forced(DepthMethod::Compute)?;
    let mut host_renderer = forced(DepthMethod::Host)?;
    let default_color_method = renderer.path_name(true);
    let default_depth_method = renderer.path_name(false);
    let mut reports = Vec::new();
    let mut out = Renders::default();
    for (name, mesh) in &meshes {
        let t = Instant::now();
        let gpu = renderer.upload(mesh)?;
        let upload_ms = t.elapsed().as_secs_f64() * 1e3;
        let timed = |renderer: &mut Renderer, out: &mut Renders, opts| -> anyhow::Result<f64> {
            let t = Instant::now();
            renderer.render_into(&gpu, &views, opts, out)?;
            Ok(t.elapsed().as_secs_f64() * 1e3)
        };
        let depth = RenderOptions::depth_only();
        let first_ms = timed(&mut renderer, &mut out, depth)?;
        let mut warm = Vec::new();
        let (mut rec, mut dev, mut rb) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..iterations {
            warm.push(timed(&mut renderer, &mut out, depth)?);
            rec.push(out.timings.record_ms);
            dev.push(out.timings.device_ms);
            rb.push(out.timings.readback_ms);
        }
        let covered: Vec<f32> = out
            .all_depth_m()
            .iter()
            .copied()
            .filter(|&z| z > 0.0)
            .collect();
        let mean_depth_m =
            covered.iter().map(|&z| z as f64).sum::<f64>() / covered.len().max(1) as f64;
        let stage = |s| RenderOptions {
            color: false,
            stage: s,
        };
        let mut draw_only = Vec::new();
        let mut draw_copy = Vec::new();
        for _ in 0..iterations {
            draw_only.push(timed(
                &mut renderer,
                &mut out,
                stage(ProfileStage::DrawOnly),
            )?);
            draw_copy.push(timed(
                &mut renderer,
                &mut out,
                stage(ProfileStage::DrawAndCopy),
            )?);
        }
        let color = color_on_all_paths(
            [
                &mut raster_renderer,
                &mut compute_renderer,
                &mut host_renderer,
            ],
            mesh,
            &views,
            iterations,
        )?;
        let color_warm_ms = match default_color_method {
            "compute" => color.compute_ms,
            "host" => color.host_ms,
            _ => color.raster_ms,
        };
        let warm_ms = median(warm);
        reports.push(MeshReport {
            name: name.to_string(),
            triangles: gpu.triangle_count(),
            upload_ms,
            first_ms,
            warm_ms,
            tiles_per_s: args.tiles as f64 / (warm_ms / 1e3),
            draw_only_ms: median(draw_only),
            draw_copy_ms: median(draw_copy),
            record_ms: median(rec),
            device_ms: median(dev),
            readback_ms: median(rb),
            color_warm_ms,
            color_tiles_per_s: args.tiles as f64 / (color_warm_ms / 1e3),
            depth_method: default_depth_method.to_string(),
            color_method: default_color_method.to_string(),
            color_raster_ms: color.raster_ms,
            color_compute_ms: color.compute_ms,
            color_host_ms: color.host_ms,
            color_raster_cpu_ms: color.cpu_ms[0],
            color_compute_cpu_ms: color.cpu_ms[1],
            color_host_cpu_ms: color.cpu_ms[2],
            color_agreement: color.agreement,
            color_host_agreement: color.host_agreement,
            host_depth_agreement: color.host_depth_agreement,
            host_mask_agreement: color.host_mask_agreement,
            covered_px: covered.len(),
            mean_depth_m,
        });
    }
    let report = RenderReport {
        adapter: renderer.adapter_info(),
        lp_num_threads: std::env::var("LP_NUM_THREADS").ok(),
        tiles: args.tiles,
        size: args.size,
        iterations,
        cull_back_faces: !args.no_cull,
        renderer_new_ms,
        meshes: reports,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

/// Warm colour timings of the three paths and how well their pixels agree.
struct ColorPaths {
    raster_ms: f64,
    compute_ms: f64,
    host_ms: f64,
    /// Raster, compute, host.
    cpu_ms: [f64; 3],
    /// Raster against compute, and host against compute: the fraction of pixels covered on
    /// both whose colours agree within `COLOR_AGREEMENT_LEVELS`.
    agreement: f64,
    host_agreement: f64,
    /// Host against compute: the fraction of pixels covered on both whose depths agree within
    /// `HOST_DEPTH_AGREEMENT_M`, and the fraction of pixels whose coverage agrees.
    host_depth_agreement: f64,
    host_mask_agreement: f64,
}

/// This process's CPU time so far (user + system, all threads), in ms; None off Linux.
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th.
    let rest = stat.get(stat.rfind(')')? + 2..)?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // The kernel reports in USER_HZ, 100 on every Linux target we run on.
    Some(ticks * 10.0)
}

/// Times `iterations` warm colour calls on each renderer (raster-, compute- and
/// host-forced), interleaved so that a busy machine slows all alike; compares the last results.
fn color_on_all_paths(
    renderers: [&mut Renderer; 3],
    mesh: &Mesh,
    views: &[View],
    iterations: usize,
) -> anyhow::Result<ColorPaths> {
    let [raster, compute, host] = renderers;
    let gpu: [GpuMesh; 3] = [
        raster.upload(mesh)?,
        compute.upload(mesh)?,
        host.upload(mesh)?,
    ];
    let mut outs = [Renders::default(), Renders::default(), Renders::default()];
    let mut times = [Vec::new(), Vec::new(), Vec::new()];
    let mut cpu_ms = [0.0; 3];
    let opts = RenderOptions::default();
    // One untimed call each allocates the targets and buffers.
    for round in 0..=iterations {
        for (k, r) in [&mut *raster, &mut *compute, &mut *host]
            .into_iter()
            .enumerate()
        {
            let (t, cpu) = (Instant::now(), process_cpu_ms());
            r.render_into(&gpu[k], views, opts, &mut outs[k])?;
            if round > 0 {
                times[k].push(t.elapsed().as_secs_f64() * 1e3);
                cpu_ms[k] += match (cpu, process_cpu_ms()) {
                    (Some(a), Some(b)) => (b - a) / iterations as f64,
                    _ => f64::NAN,
                };
            }
        }
    }
    let [a, b, c] = &outs;
    let agreement = |a: &Renders, b: &Renders| {
        let (mut both, mut close) = (0usize, 0usize);
        for i in 0..a.len() {
            for (p, q) in a.color(i).iter().zip(b.color(i)) {
                if p[3] == 255 && q[3] == 255 {
                    both += 1;
                    close += p
                        .iter()
                        .zip(q)
                        .all(|(x, y)| x.abs_diff(*y) <= COLOR_AGREEMENT_LEVELS)
                        as usize;
                }
            }
        }
        close as f64 / both.max(1) as f64
    };
    let (mut both, mut near, mut same_mask) = (0usize, 0usize, 0usize);
    for (&z, &w) in b.all_depth_m().iter().zip(c.all_depth_m()) {
        same_mask += ((z > 0.0) == (w > 0.0)) as usize;
        if z > 0.0 && w > 0.0 {
            both += 1;
            near += ((z - w).abs() <= HOST_DEPTH_AGREEMENT_M) as usize;
        }
    }
    let [raster_ms, compute_ms, host_ms] = times.map(median);
    Ok(ColorPaths {
        raster_ms,
        compute_ms,
        host_ms,
        cpu_ms,
        agreement: agreement(a, b),
        host_agreement: agreement(c, b),
        host_depth_agreement: near as f64 / both.max(1) as f64,
        host_mask_agreement: same_mask as f64 / b.all_depth_m().len().max(1) as f64,
    })
}

fn print_table(r: &RenderReport) {
    println!("adapter: {}", r.adapter);
    println!(
        "{} tiles of {}x{} px per call, median of {} warm calls; LP_NUM_THREADS={}; back-face culling {}; Renderer::new {:.0} ms",
        r.tiles,
        r.size,
        r.size,
        r.iterations,
        r.lp_num_threads.as_deref().unwrap_or("unset"),
        if r.cull_back_faces { "on" } else { "off" },
        r.renderer_new_ms
    );
    println!(
        "{:<10} {:>9} {:>9} {:>9} {:>9} {:>10} | {:>9} {:>9} {:>9} | {:>9} {:>10} | {:>9} {:>9} {:>9} {:>7} {:>7} {:>7} {:>8}",
        "mesh",
        "triangles",
        "upload",
        "first",
        "warm",
        "tiles/s",
        "draw",
        "+copy",
        "+readback",
        "colour",
        "tiles/s",
        "c.raster",
        "c.compute",
        "c.host",
        "agree",
        "h.agree",
        "h.mask",
        "h.dz"
    );
    for m in &r.meshes {
        println!(
            "{:<10} {:>9} {:>7.1}ms {:>7.1}ms {:>7.1}ms {:>10.0} | {:>7.1}ms {:>7.1}ms {:>7.1}ms | {:>7.1}ms {:>10.0} | {:>7.1}ms {:>7.1}ms {:>7.1}ms {:>6.2}% {:>6.2}% {:>6.2}% {:>7.2}%",
            m.name,
            m.triangles,
            m.upload_ms,
            m.first_ms,
            m.warm_ms,
            m.tiles_per_s,
            m.draw_only_ms,
            m.draw_copy_ms - m.draw_only_ms,
            m.readback_ms,
            m.color_warm_ms,
            m.color_tiles_per_s,
            m.color_raster_ms,
            m.color_compute_ms,
            m.color_host_ms,
            m.color_agreement * 100.0,
            m.color_host_agreement * 100.0,
            m.host_mask_agreement * 100.0,
            m.host_depth_agreement * 100.0
        );
    }
    println!("draw = draw and wait; +copy = atlas to staging buffer; +readback = map and copy out (depth only unless 'colour'; on the host path every stage is the whole call)");
    if let Some(m) = r.meshes.first() {
        println!(
            "warm = depth only on the default path here ({}); colour = the default path here ({}); c.raster / c.compute / c.host = each path forced; agree = pixels within {COLOR_AGREEMENT_LEVELS} levels on raster and compute, h.agree on host and compute; h.mask = pixels covered alike on host and compute, h.dz = pixels covered on both with depths within {:.1} mm",
            m.depth_method,
            m.color_method,
            HOST_DEPTH_AGREEMENT_M * 1e3
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_meshes_have_the_stated_triangle_counts_and_are_closed() {
        for ((_, seg, rings), want) in BENCH_MESHES.into_iter().zip([2048, 5000, 16_200]) {
            let m = bumpy_sphere(seg, rings, BENCH_RADIUS_M);
            assert_eq!(m.triangles.len(), want);
            // Closed: every edge is shared by exactly two triangles, in opposite directions.
            let mut edges = std::collections::HashMap::new();
            for t in &m.triangles {
                for k in 0..3 {
                    *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
                }
            }
            assert!(edges
                .iter()
                .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1)));
        }
    }

    #[test]
    fn bench_poses_are_seeded() {
        let a = bench_views(5, 128, 3);
        let b = bench_views(5, 128, 3);
        assert_eq!(a, b);
        assert!((a[0].camera_from_object.translation.z - BENCH_DISTANCE_M).abs() <= 0.02);
    }
}
