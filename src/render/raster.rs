//! The graphics path: an atlas of render targets (grown, never shrunk), one render pass with
//! a viewport and scissor per tile, and one copy per tile into the staging buffer.

use std::time::Instant;

use super::readback::{PaddedRows, Staged};
use super::resources::buffer_entry;
use super::{
    GpuMesh, ProfileStage, RenderError, RenderOptions, Renderer, Renders, View, BYTES_PER_TEXEL,
    COLOR_FORMAT, DEPTH_FORMAT, ZBUFFER_FORMAT,
};
use crate::geometry::sphere_outside_frustum;

/// The render targets of the atlas, grown (never shrunk) when a call needs more room.
pub(super) struct Atlas {
    width: u32,
    height: u32,
    depth_view: wgpu::TextureView,
    depth: wgpu::Texture,
    zbuffer_view: wgpu::TextureView,
    color: Option<(wgpu::Texture, wgpu::TextureView)>,
}

/// Where each tile sits in the atlas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct AtlasLayout {
    columns: u32,
    rows: u32,
}

impl AtlasLayout {
    /// A near-square grid, so that neither side hits the device limit early.
    pub(super) fn for_tiles(
        count: usize,
        tile_width: u32,
        tile_height: u32,
        max_side: u32,
    ) -> Option<AtlasLayout> {
        let max_columns = (max_side / tile_width).max(1) as usize;
        let columns = ((count as f64).sqrt().ceil() as usize).clamp(1, max_columns);
        let rows = count.div_ceil(columns);
        let fits = columns as u64 * tile_width as u64 <= max_side as u64
            && rows as u64 * tile_height as u64 <= max_side as u64;
        fits.then_some(AtlasLayout {
            columns: columns as u32,
            rows: rows as u32,
        })
    }

    fn origin(&self, i: usize, tile_width: u32, tile_height: u32) -> (u32, u32) {
        let i = i as u32;
        (
            (i % self.columns) * tile_width,
            (i / self.columns) * tile_height,
        )
    }
}

impl Renderer {
    /// A call on the graphics pipeline: `layout` places its tiles in the atlas.
    pub(super) fn render_raster(
        &mut self,
        mesh: &GpuMesh,
        views: &[View],
        layout: AtlasLayout,
        opts: RenderOptions,
        out: &mut Renders,
        started: Instant,
    ) -> Result<(), RenderError> {
        let (tw, th) = (views[0].intrinsics.width, views[0].intrinsics.height);
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        self.ensure_atlas(layout.columns * tw, layout.rows * th, opts.color);
        self.ensure_views_capacity(views.len());
        let rows = PaddedRows::new(tw, th, BYTES_PER_TEXEL);
        let tile_bytes = rows.buffer_size_padded();
        let plane_bytes = tile_bytes * views.len() as u64;
        let total_bytes = if opts.color {
            plane_bytes * 2
        } else {
            plane_bytes
        };
        self.ensure_staging(total_bytes);

        // Per-view matrices; views that cannot see the mesh are not drawn.
        self.views
            .write(&self.queue, views, self.config.near_m, self.config.far_m)?;
        let drawn: Vec<usize> = (0..views.len())
            .filter(|&i| {
                let v = &views[i];
                let center = v.camera_from_object.transform_point(mesh.center);
                !self.config.cull_views_outside_frustum
                    || !sphere_outside_frustum(
                        center,
                        mesh.radius,
                        &v.intrinsics,
                        self.config.near_m,
                        self.config.far_m,
                    )
            })
            .collect();

        let missing = || RenderError::Gpu {
            stage: "atlas allocation",
            reason: "atlas, staging or views buffer missing".into(),
        };
        let atlas = self.atlas.as_ref().ok_or_else(missing)?;
        let staging = self.staging.get().ok_or_else(missing)?;
        let views_buffer = self.views.buffer().ok_or_else(missing)?;
        let cull = self.culls(mesh) as usize;
        let frame_group = self.frame_group.get_or_insert_with(|| {
            self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("frame"),
                layout: &self.pipelines.frame_layout,
                entries: &[
                    buffer_entry(0, views_buffer),
                    buffer_entry(1, &self.shading),
                ],
            })
        });
        let color_target = if opts.color {
            atlas.color.as_ref()
        } else {
            None
        };
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("render batch"),
            });
        {
            let clear = wgpu::Operations {
                load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                store: wgpu::StoreOp::Store,
            };
            let mut attachments = vec![Some(wgpu::RenderPassColorAttachment {
                view: &atlas.depth_view,
                depth_slice: None,
                resolve_target: None,
                ops: clear,
            })];
            if let Some((_, view)) = color_target {
                attachments.push(Some(wgpu::RenderPassColorAttachment {
                    view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: clear,
                }));
            }
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("tiles"),
                color_attachments: &attachments,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &atlas.zbuffer_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        // Visibility only: the z-buffer is never read back.
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            if color_target.is_some() {
                pass.set_pipeline(&self.pipelines.color[cull]);
                pass.set_bind_group(1, &mesh.material, &[]);
                pass.set_vertex_buffer(1, mesh.attributes.slice(..));
            } else {
                pass.set_pipeline(&self.pipelines.depth[cull]);
            }
            pass.set_bind_group(0, &*frame_group, &[]);
            pass.set_vertex_buffer(0, mesh.positions.slice(..));
            pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
            for &i in &drawn {
                let (x, y) = layout.origin(i, tw, th);
                pass.set_viewport(x as f32, y as f32, tw as f32, th as f32, 0.0, 1.0);
                pass.set_scissor_rect(x, y, tw, th);
                let instance = i as u32;
                pass.draw_indexed(0..mesh.index_count, 0, instance..instance + 1);
            }
        }
        if opts.stage != ProfileStage::DrawOnly {
            // One copy per tile so that the staging buffer holds tiles contiguously.
            let mut planes = vec![(&atlas.depth, 0u64)];
            if let Some((texture, _)) = color_target {
                planes.push((texture, plane_bytes));
            }
            for (texture, base) in planes {
                for i in 0..views.len() {
                    let (x, y) = layout.origin(i, tw, th);
                    encoder.copy_texture_to_buffer(
                        wgpu::TexelCopyTextureInfo {
                            texture,
                            mip_level: 0,
                            origin: wgpu::Origin3d { x, y, z: 0 },
                            aspect: wgpu::TextureAspect::All,
                        },
                        wgpu::TexelCopyBufferInfo {
                            buffer: staging,
                            layout: wgpu::TexelCopyBufferLayout {
                                offset: base + i as u64 * tile_bytes,
                                bytes_per_row: Some(rows.bytes_per_row_padded),
                                rows_per_image: Some(rows.height),
                            },
                        },
                        wgpu::Extent3d {
                            width: tw,
                            height: th,
                            depth_or_array_layers: 1,
                        },
                    );
                }
            }
        }
        let staged = Staged::new(staging, total_bytes, views);
        self.submit_and_read(
            encoder,
            scope,
            ["recording", "drawing"],
            opts,
            started,
            staged,
            out,
            |bytes, out| {
                let pixels = tw as usize * th as usize;
                out.depth_m.resize(pixels * views.len(), 0.0);
                rows.remove_padding(
                    &bytes[..plane_bytes as usize],
                    bytemuck::cast_slice_mut(&mut out.depth_m),
                );
                if opts.color {
                    out.color.resize(pixels * views.len(), [0; 4]);
                    rows.remove_padding(
                        &bytes[plane_bytes as usize..total_bytes as usize],
                        bytemuck::cast_slice_mut(&mut out.color),
                    );
                }
            },
        )
    }

    fn ensure_atlas(&mut self, width: u32, height: u32, color: bool) {
        let fits = self
            .atlas
            .as_ref()
            .is_some_and(|a| a.width >= width && a.height >= height);
        if !fits {
            let (w, h) = match &self.atlas {
                Some(a) => (a.width.max(width), a.height.max(height)),
                None => (width, height),
            };
            let had_color = self.atlas.as_ref().is_some_and(|a| a.color.is_some());
            let depth = self.target(w, h, DEPTH_FORMAT, "depth atlas");
            let zbuffer = self.target(w, h, ZBUFFER_FORMAT, "z-buffer");
            self.atlas = Some(Atlas {
                width: w,
                height: h,
                depth_view: depth.create_view(&Default::default()),
                depth,
                zbuffer_view: zbuffer.create_view(&Default::default()),
                color: None,
            });
            if had_color {
                self.ensure_color_target();
            }
        }
        if color {
            self.ensure_color_target();
        }
    }

    fn ensure_color_target(&mut self) {
        let Some((w, h)) = self
            .atlas
            .as_ref()
            .filter(|a| a.color.is_none())
            .map(|a| (a.width, a.height))
        else {
            return;
        };
        let texture = self.target(w, h, COLOR_FORMAT, "colour atlas");
        let view = texture.create_view(&Default::default());
        if let Some(a) = self.atlas.as_mut() {
            a.color = Some((texture, view));
        }
    }

    fn target(
        &mut self,
        width: u32,
        height: u32,
        format: wgpu::TextureFormat,
        label: &str,
    ) -> wgpu::Texture {
        self.allocations += 1;
        let mut usage = wgpu::TextureUsages::RENDER_ATTACHMENT;
        if format != ZBUFFER_FORMAT {
            usage |= wgpu::TextureUsages::COPY_SRC;
        }
        self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atlas_layout_is_near_square_and_bounded() {
        let l = AtlasLayout::for_tiles(252, 128, 128, 8192).unwrap();
        assert_eq!((l.columns, l.rows), (16, 16));
        assert_eq!(l.origin(17, 128, 128), (128, 128));
        let narrow = AtlasLayout::for_tiles(100, 1000, 10, 4096).unwrap();
        assert_eq!(narrow.columns, 4);
        assert_eq!(narrow.rows, 25);
        assert!(AtlasLayout::for_tiles(1000, 512, 512, 4096).is_none());
    }
}
