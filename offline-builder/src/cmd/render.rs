//! `plumb-build render`: render colour and depth from a 3DGS PLY at given poses.
//!
//! POSES has one view per line, `name tx ty tz qx qy qz qw` (camera-to-world, TUM order);
//! blank lines and lines starting with `#` are skipped. DIR receives `name.color.png` (RGB8)
//! and `name.depth.png` (uint16 millimetres, 0 where the render's alpha is below 0.5).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use plumb_render::{GpuRenderer, RenderCamera, RenderOptions, RenderOutput, render_cpu};

/// Arguments of `plumb-build render`.
#[derive(clap::Args)]
pub struct Args {
    /// 3DGS PLY (INRIA / gsplat layout).
    #[arg(long)]
    pub gaussians: PathBuf,
    /// Lines `name tx ty tz qx qy qz qw`, camera-to-world.
    #[arg(long)]
    pub poses: PathBuf,
    /// 3x3 K as text (camera-intrinsics.txt layout), for the output size.
    #[arg(long)]
    pub intrinsics: PathBuf,
    #[arg(long)]
    pub width: u32,
    #[arg(long)]
    pub height: u32,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Render on the CPU even where a GPU exists.
    #[arg(long, conflicts_with = "gpu")]
    pub cpu: bool,
    /// Render with wgpu even on a software adapter (lavapipe); fail if there is no adapter.
    /// By default wgpu is used only on a hardware GPU, the CPU renderer otherwise.
    #[arg(long)]
    pub gpu: bool,
    /// Apply the Mip-Splatting opacity compensation.
    #[arg(long)]
    pub mip: bool,
}

fn write_view(dir: &Path, name: &str, out: &RenderOutput) -> anyhow::Result<()> {
    let rgb = image::RgbImage::from_raw(out.width, out.height, out.color_rgb8()).context("colour buffer size")?;
    plumb_dataset::write_color_png(&dir.join(format!("{name}.color.png")), &rgb)?;
    let depth: Vec<f32> = out.depth.iter().zip(&out.alpha).map(|(&d, &a)| if a >= 0.5 { d } else { 0.0 }).collect();
    plumb_dataset::write_depth_png(&dir.join(format!("{name}.depth.png")), &depth, out.width, out.height, 1000.0)?;
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    super::features::check_size("--width, --height", args.width as usize, args.height as usize)?;
    let g = plumb_gaussians::read_ply(&args.gaussians)?;
    let poses = crate::named_poses::read_named_poses(&args.poses)?;
    let k = plumb_dataset::read_intrinsics_txt(&args.intrinsics)?;
    let cams = poses
        .iter()
        .map(|(name, p)| RenderCamera::new(args.width, args.height, &k, p).with_context(|| format!("pose {name}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let opts = RenderOptions { mip_compensation: args.mip, ..Default::default() };
    let start = Instant::now();
    let gpu = match (args.cpu, args.gpu) {
        (true, _) => None,
        (false, true) => Some(GpuRenderer::new()?),
        // Default: a hardware GPU if there is one; lavapipe is slower than the CPU path.
        (false, false) => GpuRenderer::new().ok().filter(|r| !r.is_software()),
    };
    let backend = match &gpu {
        Some(r) => {
            let scene = r.upload(&g)?;
            for (chunk_cams, chunk_poses) in cams.chunks(r.max_batch).zip(poses.chunks(r.max_batch)) {
                for (out, (name, _)) in r.render_batch(&scene, chunk_cams, &opts)?.iter().zip(chunk_poses) {
                    write_view(&args.out, name, out)?;
                }
            }
            format!("wgpu, {}", r.adapter_name())
        }
        None => {
            for (cam, (name, _)) in cams.iter().zip(&poses) {
                write_view(&args.out, name, &render_cpu(&g, cam, &opts))?;
            }
            "cpu".to_string()
        }
    };
    outln!(
        "rendered {} views of {} Gaussians at {}x{} ({backend}) in {:.2} s into {}",
        poses.len(),
        g.len(),
        args.width,
        args.height,
        start.elapsed().as_secs_f64(),
        args.out.display()
    )?;
    Ok(())
}
