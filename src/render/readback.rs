//! Getting a call's pixels back: submitting the recorded work, waiting for the device, mapping
//! the staging buffer and handing its bytes to the path's decoder; and [`PaddedRows`], the
//! row layout of every texture copied into a buffer.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::{ProfileStage, RenderError, RenderOptions, Renderer, Renders, View};

/// Vulkan/wgpu rule for `bytes_per_row` of texture ↔ buffer copies.
const ROW_ALIGNMENT: u32 = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;

/// Rows of a texture copied into a buffer: each row starts at a multiple of 256 bytes
/// ([`wgpu::COPY_BYTES_PER_ROW_ALIGNMENT`]), so it is padded to there, and the padding is
/// stripped after mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct PaddedRows {
    /// Bytes of one row's texels.
    pub(super) bytes_per_row_unpadded: u32,
    /// Bytes one row takes in the buffer (`bytes_per_row` of the copy).
    pub(super) bytes_per_row_padded: u32,
    /// Rows of one image (`rows_per_image` of the copy).
    pub(super) height: u32,
}

impl PaddedRows {
    pub(super) fn new(width: u32, height: u32, bytes_per_texel: u32) -> PaddedRows {
        let bytes_per_row_unpadded = width * bytes_per_texel;
        PaddedRows {
            bytes_per_row_unpadded,
            bytes_per_row_padded: bytes_per_row_unpadded.next_multiple_of(ROW_ALIGNMENT),
            height,
        }
    }

    /// Buffer bytes of one image.
    pub(super) fn buffer_size_padded(&self) -> u64 {
        self.bytes_per_row_padded as u64 * self.height as u64
    }

    /// Copies padded rows (of any number of images back to back) into tightly packed rows,
    /// as many as `dst` holds.
    pub(super) fn remove_padding(&self, src: &[u8], dst: &mut [u8]) {
        let tight = self.bytes_per_row_unpadded as usize;
        let padded = self.bytes_per_row_padded as usize;
        if tight == padded {
            dst.copy_from_slice(&src[..dst.len()]);
            return;
        }
        for (row_out, row_in) in dst.chunks_exact_mut(tight).zip(src.chunks_exact(padded)) {
            row_out.copy_from_slice(&row_in[..tight]);
        }
    }
}

/// Where a call leaves its pixels: the first `bytes` of `buffer`, `count` tiles of
/// `tile_width × tile_height`.
pub(super) struct Staged<'a> {
    buffer: &'a wgpu::Buffer,
    bytes: u64,
    tile_width: u32,
    tile_height: u32,
    count: usize,
}

impl<'a> Staged<'a> {
    /// The tiles of `views` in the first `bytes` of `buffer`.
    pub(super) fn new(buffer: &'a wgpu::Buffer, bytes: u64, views: &[View]) -> Staged<'a> {
        Staged {
            buffer,
            bytes,
            tile_width: views[0].intrinsics.width,
            tile_height: views[0].intrinsics.height,
            count: views.len(),
        }
    }
}

impl Renderer {
    /// Submits the recorded work, checks it for validation errors and records the timings.
    /// A profiling call stops after the device has finished. A full call maps the staged
    /// bytes, lets `decode` fill `out` from them, unmaps, and sets `out`'s tile size, count
    /// and readback time. `stages` names the recording and the device work in errors.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn submit_and_read(
        &self,
        encoder: wgpu::CommandEncoder,
        scope: wgpu::ErrorScopeGuard,
        stages: [&'static str; 2],
        opts: RenderOptions,
        started: Instant,
        staged: Staged<'_>,
        out: &mut Renders,
        decode: impl FnOnce(&[u8], &mut Renders),
    ) -> Result<(), RenderError> {
        let slice = staged.buffer.slice(0..staged.bytes);
        self.queue.submit([encoder.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                stage: stages[0],
                reason: e.to_string(),
            });
        }
        let submitted = Instant::now();
        out.timings.record_ms = ms(started, submitted);
        if opts.stage != ProfileStage::Full {
            self.wait(stages[1])?;
            out.timings.device_ms = ms(submitted, Instant::now());
            return Ok(());
        }
        map_and_wait(&self.device, &slice)?;
        let waited = Instant::now();
        out.timings.device_ms = ms(submitted, waited);
        {
            let mapped = slice.get_mapped_range().map_err(|e| RenderError::Gpu {
                stage: "reading the staging buffer",
                reason: e.to_string(),
            })?;
            decode(&mapped, out);
        }
        staged.buffer.unmap();
        out.tile_width = staged.tile_width;
        out.tile_height = staged.tile_height;
        out.count = staged.count;
        out.timings.readback_ms = ms(waited, Instant::now());
        Ok(())
    }

    fn wait(&self, stage: &'static str) -> Result<(), RenderError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| RenderError::Gpu {
                stage,
                reason: e.to_string(),
            })
    }
}

/// Maps `slice` for reading and blocks until the device is done and the map has happened.
fn map_and_wait(device: &wgpu::Device, slice: &wgpu::BufferSlice<'_>) -> Result<(), RenderError> {
    let mapped: Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>> = Arc::new(Mutex::new(None));
    let slot = Arc::clone(&mapped);
    slice.map_async(wgpu::MapMode::Read, move |r| {
        if let Ok(mut s) = slot.lock() {
            *s = Some(r);
        }
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| RenderError::Gpu {
            stage: "waiting for the device",
            reason: e.to_string(),
        })?;
    let result = mapped.lock().ok().and_then(|mut s| s.take());
    match result {
        Some(Ok(())) => Ok(()),
        Some(Err(e)) => Err(RenderError::Gpu {
            stage: "mapping the staging buffer",
            reason: e.to_string(),
        }),
        None => Err(RenderError::Gpu {
            stage: "mapping the staging buffer",
            reason: "the map callback did not run after the wait".into(),
        }),
    }
}

fn ms(a: Instant, b: Instant) -> f64 {
    (b - a).as_secs_f64() * 1e3
}
