//! Offscreen rendering of the two CALVIN cameras with MuJoCo's own renderer on an OSMesa
//! (Mesa llvmpipe) GL context. One `Renderer` per thread: the GL context and `MjrContext` are
//! created, used and dropped on the thread that owns the environment.
//!
//! Lights are logical state in our simulator (as in CALVIN), so the LED and bulb colours are set on
//! the visual scene right before drawing: LED green when on, bulb yellow when on, white when off.

use super::scene::Scene;
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::traits::ModelType;
use std::ffi::c_void;

const OSMESA_RGBA: u32 = 0x1908; // GL_RGBA
const GL_UNSIGNED_BYTE: u32 = 0x1401;

unsafe extern "C" {
    fn OSMesaCreateContextExt(
        format: u32,
        depth_bits: i32,
        stencil_bits: i32,
        accum_bits: i32,
        share: *mut c_void,
    ) -> *mut c_void;
    fn OSMesaMakeCurrent(ctx: *mut c_void, buffer: *mut c_void, kind: u32, width: i32, height: i32) -> u8;
    fn OSMesaDestroyContext(ctx: *mut c_void);
}

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("OSMesa could not create a GL context (is libosmesa6 installed? run tools/setup.sh)")]
    Context,
    #[error("OSMesa could not make its GL context current")]
    MakeCurrent,
    #[error("image size {0} exceeds the scene's offscreen buffer {1}")]
    TooLarge(u32, u32),
    #[error("reading pixels failed: {0}")]
    Read(String),
}

/// An OSMesa context, current on the creating thread. `!Send` by its raw pointer.
struct GlContext {
    ctx: *mut c_void,
    _buffer: Vec<u8>,
}

impl GlContext {
    fn new(width: i32, height: i32) -> Result<GlContext, RenderError> {
        // SAFETY: plain OSMesa C calls; the buffer outlives the context (dropped after it).
        unsafe {
            let ctx = OSMesaCreateContextExt(OSMESA_RGBA, 24, 8, 0, std::ptr::null_mut());
            if ctx.is_null() {
                return Err(RenderError::Context);
            }
            let mut buffer = vec![0u8; (width * height * 4) as usize];
            if OSMesaMakeCurrent(ctx, buffer.as_mut_ptr() as *mut c_void, GL_UNSIGNED_BYTE, width, height) == 0 {
                OSMesaDestroyContext(ctx);
                return Err(RenderError::MakeCurrent);
            }
            Ok(GlContext { ctx, _buffer: buffer })
        }
    }
}

impl Drop for GlContext {
    fn drop(&mut self) {
        // SAFETY: the context was created by OSMesaCreateContextExt and is destroyed once.
        unsafe { OSMesaDestroyContext(self.ctx) }
    }
}

/// Which camera to render.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Camera {
    Static,
    Gripper,
}

/// Offscreen renderer for one environment. Field order matters: the MuJoCo GL context must be
/// dropped while the OSMesa context still exists, so `gl` comes last.
pub struct Renderer {
    scene: MjvScene,
    opt: MjvOption,
    pert: MjvPerturb,
    cams: [MjvCamera; 2],
    sizes: [u32; 2],
    led_geom: i32,
    bulb_geom: i32,
    /// Bottom-up RGB scratch buffer (MuJoCo's pixel order).
    scratch: Vec<u8>,
    con: MjrContext,
    gl: GlContext,
}

/// The light states that colour the LED and the bulb.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Lamps {
    pub led: bool,
    pub bulb: bool,
}

impl Renderer {
    pub fn new(scene: &Scene, static_size: u32, gripper_size: u32) -> Result<Renderer, RenderError> {
        let model = &*scene.model;
        let off = model.ffi().vis.global.offwidth.min(model.ffi().vis.global.offheight) as u32;
        for s in [static_size, gripper_size] {
            if s > off {
                return Err(RenderError::TooLarge(s, off));
            }
        }
        let gl = GlContext::new(off as i32, off as i32)?;
        // SAFETY: a GL context is current on this thread and stays so for the renderer's life.
        let mut con = unsafe { MjrContext::new(model) };
        con.offscreen();
        let scene_v = MjvScene::new(model, 400);
        let opt = MjvOption::default();
        let pert = MjvPerturb::default();
        let cams = [MjvCamera::new_fixed(scene.ids.static_cam), MjvCamera::new_fixed(scene.ids.gripper_cam)];
        let max = static_size.max(gripper_size) as usize;
        Ok(Renderer {
            scene: scene_v,
            opt,
            pert,
            cams,
            sizes: [static_size, gripper_size],
            led_geom: scene.ids.led_geom as i32,
            bulb_geom: scene.ids.bulb_geom as i32,
            scratch: vec![0; max * max * 3],
            con,
            gl,
        })
    }

    pub fn size(&self, cam: Camera) -> u32 {
        self.sizes[cam as usize]
    }

    /// Renders `cam` into `out` (upright, row-major RGB, `size × size × 3` bytes).
    pub fn render_into<M: ModelType>(
        &mut self,
        data: &mut MjData<M>,
        lamps: Lamps,
        cam: Camera,
        out: &mut [u8],
    ) -> Result<(), RenderError> {
        let _ = &self.gl;
        let k = cam as usize;
        let size = self.sizes[k] as usize;
        assert_eq!(out.len(), size * size * 3, "output buffer has the wrong size");
        self.scene.update(data, &self.opt, &self.pert, &mut self.cams[k]);
        self.colour_lamps(lamps);
        let viewport = MjrRectangle::new(0, 0, size as i32, size as i32);
        self.scene.render(&viewport, &self.con);
        let n = size * size * 3;
        self.con
            .read_pixels(Some(&mut self.scratch[..n]), None, &viewport)
            .map_err(|e| RenderError::Read(e.to_string()))?;
        // MuJoCo's rows come bottom-up: flip them.
        let row = size * 3;
        for r in 0..size {
            let src = &self.scratch[(size - 1 - r) * row..(size - r) * row];
            out[r * row..(r + 1) * row].copy_from_slice(src);
        }
        Ok(())
    }

    fn colour_lamps(&mut self, lamps: Lamps) {
        // SAFETY: we only edit colours of geoms that mjv_updateScene just wrote.
        let ffi = unsafe { self.scene.ffi_mut() };
        let n = ffi.ngeom as usize;
        for g in 0..n {
            // SAFETY: g < ngeom ≤ maxgeom, inside the scene's geom buffer.
            let geom = unsafe { &mut *ffi.geoms.add(g) };
            if geom.objtype != MjtObj::mjOBJ_GEOM as i32 {
                continue;
            }
            if geom.objid == self.led_geom {
                geom.rgba = if lamps.led { [0.0, 1.0, 0.0, 1.0] } else { [1.0, 1.0, 1.0, 1.0] };
            } else if geom.objid == self.bulb_geom {
                geom.rgba = if lamps.bulb { [1.0, 1.0, 0.0, 1.0] } else { [1.0, 1.0, 1.0, 1.0] };
            }
        }
    }
}
