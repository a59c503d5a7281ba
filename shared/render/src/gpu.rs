//! The wgpu compute rasteriser. WGSL lives in the repository's shaders/ folder.
//!
//! Per view: project + SH (one invocation per Gaussian) -> stable radix sort of Gaussians by
//! view depth -> tile counts in depth order, exclusive scan -> [read back the intersection
//! count] -> one (tile, Gaussian) pair per touched tile -> stable radix sort by tile -> tile
//! ranges -> rasterise (one workgroup per 16x16 tile). Views are batched: every view of a
//! batch is encoded before one submission, so a batch costs two CPU-GPU round trips (the
//! intersection counts, then the images) whatever its size.

use std::sync::{Arc, Mutex, mpsc};

use bytemuck::{Pod, Zeroable};
use plumb_gaussians::Gaussians;
use wgpu::util::DeviceExt;

use crate::{RenderCamera, RenderOptions, RenderOutput, TILE};

const COMMON: &str = include_str!("../../../shaders/common.wgsl");
const PROJECT: &str = include_str!("../../../shaders/project.wgsl");
const TILES: &str = include_str!("../../../shaders/tiles.wgsl");
const SCAN: &str = include_str!("../../../shaders/scan.wgsl");
const SORT: &str = include_str!("../../../shaders/sort.wgsl");
const RASTERIZE: &str = include_str!("../../../shaders/rasterize.wgsl");

/// Why the GPU path could not render.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpuError {
    /// No wgpu adapter (no Vulkan driver; install mesa-vulkan-drivers for lavapipe).
    #[error("no wgpu adapter found ({0}); install mesa-vulkan-drivers for the lavapipe CPU driver")]
    NoAdapter(String),
    /// The adapter refused to create a device.
    #[error("wgpu device request failed: {0}")]
    Device(String),
    /// A validation, out-of-memory or device-lost error from wgpu.
    #[error("wgpu error: {0}")]
    Wgpu(String),
    /// A buffer would exceed the adapter's limits.
    #[error("{what} needs {bytes} bytes, above the adapter's {limit}-byte buffer limit")]
    TooLarge { what: &'static str, bytes: u64, limit: u64 },
    /// The scene was uploaded by another renderer or has no Gaussians.
    #[error("scene does not belong to this renderer")]
    ForeignScene,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ViewUniform {
    r0: [f32; 4],
    r1: [f32; 4],
    r2: [f32; 4],
    cam_pos: [f32; 4],
    intr: [f32; 4],
    params: [f32; 4],
    dims: [u32; 4],
    counts: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GaussGpu {
    pos: [f32; 4],
    rot: [f32; 4],
    scale: [f32; 4],
    dc: [f32; 4],
}

const SPLAT_BYTES: u64 = 48;

struct Pipelines {
    project: wgpu::ComputePipeline,
    gather: wgpu::ComputePipeline,
    duplicate: wgpu::ComputePipeline,
    ranges: wgpu::ComputePipeline,
    scan_blocks: wgpu::ComputePipeline,
    add_offsets: wgpu::ComputePipeline,
    sort_count: wgpu::ComputePipeline,
    sort_scatter: wgpu::ComputePipeline,
    rasterize: wgpu::ComputePipeline,
}

/// Gaussians uploaded to the GPU once, rendered from many views.
pub struct GpuScene {
    gauss: wgpu::Buffer,
    sh: wgpu::Buffer,
    n: u32,
    coeffs: u32,
    owner: usize,
}

/// A wgpu device with the rasteriser's pipelines.
pub struct GpuRenderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    errors: Arc<Mutex<Vec<String>>>,
    pipes: Pipelines,
    max_buffer: u64,
    /// Views encoded per submission.
    pub max_batch: usize,
}

struct PhaseA {
    uniform: wgpu::Buffer,
    splats: wgpu::Buffer,
    depth_vals: wgpu::Buffer,
}

impl GpuRenderer {
    /// Opens the first adapter wgpu offers (Vulkan: a real GPU or lavapipe).
    pub fn new() -> Result<Self, GpuError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        desc.flags = wgpu::InstanceFlags::empty().with_env();
        let instance = wgpu::Instance::new(desc);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("plumb-render"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));
        let module = |label: &str, src: String| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some(label), source: wgpu::ShaderSource::Wgsl(src.into()) })
        };
        let project = module("project", format!("{COMMON}\n{PROJECT}"));
        let tiles = module("tiles", format!("{COMMON}\n{TILES}"));
        let scan = module("scan", SCAN.to_string());
        let sort = module("sort", SORT.to_string());
        let raster = module("rasterize", format!("{COMMON}\n{RASTERIZE}"));
        let pipe = |m: &wgpu::ShaderModule, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: m,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let pipes = Pipelines {
            project: pipe(&project, "project"),
            gather: pipe(&tiles, "gather_touched"),
            duplicate: pipe(&tiles, "duplicate"),
            ranges: pipe(&tiles, "tile_ranges"),
            scan_blocks: pipe(&scan, "scan_blocks"),
            add_offsets: pipe(&scan, "add_offsets"),
            sort_count: pipe(&sort, "count"),
            sort_scatter: pipe(&sort, "scatter"),
            rasterize: pipe(&raster, "rasterize"),
        };
        let max_buffer = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let r = Self { device, queue, info, errors, pipes, max_buffer, max_batch: 4 };
        r.check_errors()?;
        Ok(r)
    }

    /// The adapter's name and device type, e.g. "llvmpipe (LLVM 15.0.6, 256 bits) (Cpu)".
    pub fn adapter_name(&self) -> String {
        format!("{} ({:?})", self.info.name, self.info.device_type)
    }

    /// Whether the adapter is a software rasteriser (lavapipe): there the CPU path is faster.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    fn check_errors(&self) -> Result<(), GpuError> {
        let mut v = self.errors.lock().map_err(|_| GpuError::Wgpu("error sink poisoned".into()))?;
        if v.is_empty() { Ok(()) } else { Err(GpuError::Wgpu(std::mem::take(&mut *v).join("; "))) }
    }

    fn storage(&self, what: &'static str, bytes: u64, extra: wgpu::BufferUsages) -> Result<wgpu::Buffer, GpuError> {
        let bytes = bytes.max(16);
        if bytes > self.max_buffer {
            return Err(GpuError::TooLarge { what, bytes, limit: self.max_buffer });
        }
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | extra,
            mapped_at_creation: false,
        }))
    }

    fn uniform<T: Pod>(&self, v: &T) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: None, contents: bytemuck::bytes_of(v), usage: wgpu::BufferUsages::UNIFORM })
    }

    fn bind(&self, pipe: &wgpu::ComputePipeline, entries: &[(u32, &wgpu::Buffer)]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> =
            entries.iter().map(|(b, buf)| wgpu::BindGroupEntry { binding: *b, resource: buf.as_entire_binding() }).collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor { label: None, layout: &pipe.get_bind_group_layout(0), entries: &entries })
    }

    fn dispatch(enc: &mut wgpu::CommandEncoder, pipe: &wgpu::ComputePipeline, bg: &wgpu::BindGroup, x: u32, y: u32) {
        if x == 0 || y == 0 {
            return;
        }
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
        pass.set_pipeline(pipe);
        pass.set_bind_group(0, bg, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    fn groups(&self, n: u32, per_group: u32) -> Result<u32, GpuError> {
        let g = n.div_ceil(per_group);
        if g > 65535 {
            return Err(GpuError::TooLarge { what: "dispatch", bytes: n as u64, limit: 65535 * per_group as u64 });
        }
        Ok(g)
    }

    /// Uploads Gaussians (validated by their constructor / reader) for rendering. The DC colour
    /// stays f32; higher SH bands go up as f16 pairs (half the memory; the colour they add
    /// changes by < 1e-3, far below the 40 dB agreement bound).
    pub fn upload(&self, g: &Gaussians) -> Result<GpuScene, GpuError> {
        let k = g.coeffs();
        let words = rest_words(k);
        let data: Vec<GaussGpu> = (0..g.len())
            .map(|i| {
                let p = g.positions[i];
                let s = g.log_scales[i];
                let dc = g.sh_of(i)[0];
                GaussGpu { pos: [p[0], p[1], p[2], g.opacity_logits[i]], rot: g.rotations[i], scale: [s[0], s[1], s[2], 0.0], dc: [dc[0], dc[1], dc[2], 0.0] }
            })
            .collect();
        let mut rest = Vec::with_capacity(g.len() * words);
        for i in 0..g.len() {
            let halves: Vec<u16> = g.sh_of(i)[1..].iter().flatten().map(|v| half::f16::from_f32(*v).to_bits()).collect();
            rest.extend((0..words).map(|w| {
                let lo = halves.get(2 * w).copied().unwrap_or(0) as u32;
                let hi = halves.get(2 * w + 1).copied().unwrap_or(0) as u32;
                lo | (hi << 16)
            }));
        }
        let init = |what: &'static str, contents: &[u8]| -> Result<wgpu::Buffer, GpuError> {
            let bytes = contents.len() as u64;
            if bytes > self.max_buffer {
                return Err(GpuError::TooLarge { what, bytes, limit: self.max_buffer });
            }
            let mut padded = contents.to_vec();
            padded.resize(contents.len().max(16), 0);
            Ok(self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(what), contents: &padded, usage: wgpu::BufferUsages::STORAGE }))
        };
        let scene = GpuScene {
            gauss: init("Gaussians", bytemuck::cast_slice(&data))?,
            sh: init("SH coefficients", bytemuck::cast_slice(&rest))?,
            n: g.len() as u32,
            coeffs: k as u32,
            owner: self as *const Self as usize,
        };
        self.check_errors()?;
        Ok(scene)
    }

    /// Renders one view.
    pub fn render(&self, scene: &GpuScene, cam: &RenderCamera, opts: &RenderOptions) -> Result<RenderOutput, GpuError> {
        Ok(self.render_batch(scene, std::slice::from_ref(cam), opts)?.remove(0))
    }

    /// Renders many views, `max_batch` per submission.
    pub fn render_batch(&self, scene: &GpuScene, cams: &[RenderCamera], opts: &RenderOptions) -> Result<Vec<RenderOutput>, GpuError> {
        if scene.owner != self as *const Self as usize {
            return Err(GpuError::ForeignScene);
        }
        let mut out = Vec::with_capacity(cams.len());
        for chunk in cams.chunks(self.max_batch.max(1)) {
            if scene.n == 0 {
                out.extend(chunk.iter().map(|c| RenderOutput::new(c.width, c.height)));
                continue;
            }
            out.extend(self.render_chunk(scene, chunk, opts)?);
        }
        Ok(out)
    }

    fn view_uniform(cam: &RenderCamera, opts: &RenderOptions, scene: &GpuScene) -> ViewUniform {
        let r = cam.rotation;
        let t = cam.translation;
        let (tw, th) = cam.tiles();
        ViewUniform {
            r0: [r[0][0], r[0][1], r[0][2], t[0]],
            r1: [r[1][0], r[1][1], r[1][2], t[1]],
            r2: [r[2][0], r[2][1], r[2][2], t[2]],
            cam_pos: [cam.position[0], cam.position[1], cam.position[2], opts.near],
            intr: [cam.fx, cam.fy, cam.cx, cam.cy],
            params: [cam.width as f32, cam.height as f32, opts.low_pass, if opts.mip_compensation { 1.0 } else { 0.0 }],
            dims: [cam.width, cam.height, tw, th],
            counts: [scene.n, scene.coeffs, 0, rest_words(scene.coeffs as usize) as u32],
        }
    }

    fn render_chunk(&self, scene: &GpuScene, cams: &[RenderCamera], opts: &RenderOptions) -> Result<Vec<RenderOutput>, GpuError> {
        let n = scene.n;
        let n4 = n as u64 * 4;
        let rw = wgpu::BufferUsages::empty();
        let src = wgpu::BufferUsages::COPY_SRC;
        let mut enc = self.device.create_command_encoder(&Default::default());
        let totals = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("totals"),
            size: 4 * cams.len() as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut phase_a = Vec::with_capacity(cams.len());
        for (v, cam) in cams.iter().enumerate() {
            let uniform = self.uniform(&Self::view_uniform(cam, opts, scene));
            let splats = self.storage("splats", n as u64 * SPLAT_BYTES, rw)?;
            let keys = [self.storage("depth keys", n4, rw)?, self.storage("depth keys", n4, rw)?];
            let vals = [self.storage("depth vals", n4, rw)?, self.storage("depth vals", n4, rw)?];
            let touched = self.storage("touched", n4, rw)?;
            let touched_sorted = self.storage("offsets", n4, rw)?;
            let bg =
                self.bind(&self.pipes.project, &[(0, &uniform), (1, &scene.gauss), (2, &scene.sh), (3, &splats), (4, &keys[0]), (5, &vals[0]), (6, &touched)]);
            Self::dispatch(&mut enc, &self.pipes.project, &bg, self.groups(n, 256)?, 1);
            let s = self.encode_sort(&mut enc, &keys, &vals, n, 32)?;
            let [va, vb] = vals;
            let depth_vals = if s == 0 { va } else { vb };
            let params = self.uniform(&[n, 0, 0, 0]);
            let bg = self.bind(&self.pipes.gather, &[(1, &depth_vals), (2, &touched), (3, &touched_sorted), (10, &params)]);
            Self::dispatch(&mut enc, &self.pipes.gather, &bg, self.groups(n, 256)?, 1);
            let total = self.encode_scan(&mut enc, &touched_sorted, n)?;
            enc.copy_buffer_to_buffer(&total, 0, &totals, 4 * v as u64, 4);
            // touched_sorted now holds the exclusive offsets.
            phase_a.push((PhaseA { uniform, splats, depth_vals }, touched_sorted));
        }
        self.queue.submit([enc.finish()]);
        let counts: Vec<u32> = bytemuck::cast_slice(&self.read_back(&totals)?).to_vec();

        let mut enc = self.device.create_command_encoder(&Default::default());
        let mut staging = Vec::with_capacity(cams.len());
        for ((a, offsets), (cam, &m)) in phase_a.iter().zip(cams.iter().zip(&counts)) {
            let (tw, th) = cam.tiles();
            let num_tiles = tw * th;
            let m4 = m as u64 * 4;
            let keys = [self.storage("tile keys", m4, rw)?, self.storage("tile keys", m4, rw)?];
            let vals = [self.storage("tile vals", m4, rw)?, self.storage("tile vals", m4, rw)?];
            let ranges = self.storage("tile ranges", num_tiles as u64 * 8, wgpu::BufferUsages::COPY_DST)?;
            enc.clear_buffer(&ranges, 0, None);
            let params = self.uniform(&[n, m, num_tiles, 0]);
            let bg = self
                .bind(&self.pipes.duplicate, &[(0, &a.uniform), (1, &a.depth_vals), (4, offsets), (5, &a.splats), (6, &keys[0]), (7, &vals[0]), (10, &params)]);
            Self::dispatch(&mut enc, &self.pipes.duplicate, &bg, self.groups(n, 256)?, 1);
            let tile_bits = 32 - (num_tiles.max(2) - 1).leading_zeros();
            let s = if m > 0 { self.encode_sort(&mut enc, &keys, &vals, m, tile_bits)? } else { 0 };
            let bg = self.bind(&self.pipes.ranges, &[(8, &keys[s]), (9, &ranges), (10, &params)]);
            Self::dispatch(&mut enc, &self.pipes.ranges, &bg, self.groups(m, 256)?, 1);
            let px = (cam.width * cam.height) as u64;
            let color = self.storage("colour", px * 16, src)?;
            let depth = self.storage("depth", px * 4, src)?;
            let bg = self.bind(&self.pipes.rasterize, &[(0, &a.uniform), (1, &ranges), (2, &vals[s]), (3, &a.splats), (4, &color), (5, &depth)]);
            Self::dispatch(&mut enc, &self.pipes.rasterize, &bg, tw, th);
            let read = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size: px * 20,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            enc.copy_buffer_to_buffer(&color, 0, &read, 0, px * 16);
            enc.copy_buffer_to_buffer(&depth, 0, &read, px * 16, px * 4);
            staging.push(read);
        }
        self.queue.submit([enc.finish()]);
        let mut outs = Vec::with_capacity(cams.len());
        for (cam, read) in cams.iter().zip(&staging) {
            let bytes = self.read_back(read)?;
            let px = (cam.width * cam.height) as usize;
            let rgba: &[[f32; 4]] = bytemuck::cast_slice(&bytes[..px * 16]);
            let depth: &[f32] = bytemuck::cast_slice(&bytes[px * 16..]);
            outs.push(RenderOutput {
                width: cam.width,
                height: cam.height,
                color: rgba.iter().map(|c| [c[0], c[1], c[2]]).collect(),
                alpha: rgba.iter().map(|c| c[3]).collect(),
                depth: depth.to_vec(),
            });
        }
        Ok(outs)
    }

    /// Maps a MAP_READ buffer after the last submission and copies it out.
    fn read_back(&self, buf: &wgpu::Buffer) -> Result<Vec<u8>, GpuError> {
        let (tx, rx) = mpsc::channel();
        buf.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Wgpu(e.to_string()))?;
        self.check_errors()?;
        rx.recv().map_err(|e| GpuError::Wgpu(e.to_string()))?.map_err(|e| GpuError::Wgpu(e.to_string()))?;
        let data = buf.get_mapped_range(..).map_err(|e| GpuError::Wgpu(e.to_string()))?.to_vec();
        buf.unmap();
        Ok(data)
    }

    /// In-place exclusive scan of `n` u32; returns a buffer whose first word is the total.
    fn encode_scan(&self, enc: &mut wgpu::CommandEncoder, data: &wgpu::Buffer, n: u32) -> Result<wgpu::Buffer, GpuError> {
        let blocks = self.groups(n, 1024)?;
        let sums = self.storage("scan sums", blocks as u64 * 4, wgpu::BufferUsages::COPY_SRC)?;
        let params = self.uniform(&[n, 0, 0, 0]);
        let bg = self.bind(&self.pipes.scan_blocks, &[(0, &params), (1, data), (2, &sums)]);
        Self::dispatch(enc, &self.pipes.scan_blocks, &bg, blocks, 1);
        if blocks == 1 {
            return Ok(sums);
        }
        let total = self.encode_scan(enc, &sums, blocks)?;
        let bg = self.bind(&self.pipes.add_offsets, &[(0, &params), (1, data), (2, &sums)]);
        Self::dispatch(enc, &self.pipes.add_offsets, &bg, blocks, 1);
        Ok(total)
    }

    /// Stable radix sort of `n` pairs on the low `bits` bits of the keys, ping-ponging between
    /// the two buffers; returns which of them holds the result.
    fn encode_sort(&self, enc: &mut wgpu::CommandEncoder, keys: &[wgpu::Buffer; 2], vals: &[wgpu::Buffer; 2], n: u32, bits: u32) -> Result<usize, GpuError> {
        let blocks = self.groups(n, 1024)?;
        let hist = self.storage("radix histogram", 16 * blocks as u64 * 4, wgpu::BufferUsages::empty())?;
        let passes = bits.div_ceil(4);
        for p in 0..passes {
            let (s, d) = ((p % 2) as usize, ((p + 1) % 2) as usize);
            let params = self.uniform(&[n, 4 * p, blocks, 0]);
            let bg = self.bind(&self.pipes.sort_count, &[(0, &params), (1, &keys[s]), (3, &hist)]);
            Self::dispatch(enc, &self.pipes.sort_count, &bg, blocks, 1);
            self.encode_scan(enc, &hist, 16 * blocks)?;
            let bg = self.bind(&self.pipes.sort_scatter, &[(0, &params), (1, &keys[s]), (2, &vals[s]), (3, &hist), (4, &keys[d]), (5, &vals[d])]);
            Self::dispatch(enc, &self.pipes.sort_scatter, &bg, blocks, 1);
        }
        Ok((passes % 2) as usize)
    }
}

/// u32 words of packed f16 pairs holding the non-DC SH of one Gaussian.
fn rest_words(coeffs: usize) -> usize {
    (3 * (coeffs - 1)).div_ceil(2)
}

/// Tile edge the GPU workgroups use; must equal shaders/common.wgsl's TILE.
const _: () = assert!(TILE == 16);
