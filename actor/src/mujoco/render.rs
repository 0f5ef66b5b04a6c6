//! Headless rendering with MuJoCo's own renderer (`mjv_updateScene`, `mjr_render`,
//! `mjr_readPixels`) on a software OpenGL context from Mesa's OSMesa: no window system, no GPU.
//!
//! OSMesa is opened at run time (`libOSMesa.so`, Debian's `libosmesa6-dev`, installed by
//! `deploy/setup.sh`), so training binaries do not depend on it; MuJoCo's GL loader finds the
//! library already loaded and takes its functions from `OSMesaGetProcAddress`.
//!
//! Rendering never touches the env's `mjData`: each frame copies the state (qpos, qvel, mocap,
//! time) into the renderer's own `mjData` and runs `mj_forward` there, so a rendered episode's
//! trajectory is the unrendered one bit for bit. Markers (the goal) move scene geoms of sites,
//! not the model, unlike gymnasium-robotics' `_render_callback` which writes `model.site_pos`.

use std::ffi::{CString, c_int, c_uint, c_void};
use std::sync::Arc;

use super::{Data, MjError, Model, sys};

/// Errors of the renderer.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("cannot open Mesa's OSMesa ({0}): install libosmesa6-dev (deploy/setup.sh does) for headless rendering")]
    NoOsMesa(String),
    #[error("OSMesa: {0}")]
    Context(&'static str),
    #[error("frame size {width}×{height} out of range 16..=4096")]
    Size { width: usize, height: usize },
    #[error("MuJoCo cannot render offscreen (buffer {width}×{height}): {reason}")]
    MuJoCo { width: usize, height: usize, reason: &'static str },
    #[error("the model is shared; load a model of its own to render with")]
    SharedModel,
    #[error(transparent)]
    Mj(#[from] MjError),
}

/// A free camera as gymnasium's `default_camera_config`: looking at `lookat` from `distance`,
/// `azimuth` and `elevation` in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub lookat: [f64; 3],
    pub distance: f64,
    pub azimuth: f64,
    pub elevation: f64,
}

/// The OSMesa entry points used here.
struct OsMesa {
    create: unsafe extern "C" fn(c_uint, c_int, c_int, c_int, *mut c_void) -> *mut c_void,
    make_current: unsafe extern "C" fn(*mut c_void, *mut c_void, c_uint, c_int, c_int) -> u8,
    destroy: unsafe extern "C" fn(*mut c_void),
    // Last: dropped after the function pointers' last use.
    _lib: libloading::Library,
}

const OSMESA_RGBA: c_uint = 0x1908;
const GL_UNSIGNED_BYTE: c_uint = 0x1401;

impl OsMesa {
    fn open() -> Result<OsMesa, RenderError> {
        let mut last = String::new();
        for name in ["libOSMesa.so", "libOSMesa.so.8"] {
            // SAFETY: loading a shared library runs its initialisers; Mesa's have no
            // preconditions on the caller.
            match unsafe { libloading::Library::new(name) } {
                Ok(lib) => {
                    // SAFETY: the signatures are those of GL/osmesa.h (Mesa 22).
                    let f = unsafe {
                        (
                            *lib.get::<unsafe extern "C" fn(c_uint, c_int, c_int, c_int, *mut c_void) -> *mut c_void>(
                                b"OSMesaCreateContextExt\0",
                            )
                            .map_err(|e| RenderError::NoOsMesa(e.to_string()))?,
                            *lib.get::<unsafe extern "C" fn(*mut c_void, *mut c_void, c_uint, c_int, c_int) -> u8>(
                                b"OSMesaMakeCurrent\0",
                            )
                            .map_err(|e| RenderError::NoOsMesa(e.to_string()))?,
                            *lib.get::<unsafe extern "C" fn(*mut c_void)>(b"OSMesaDestroyContext\0")
                                .map_err(|e| RenderError::NoOsMesa(e.to_string()))?,
                        )
                    };
                    return Ok(OsMesa { create: f.0, make_current: f.1, destroy: f.2, _lib: lib });
                }
                Err(e) => last = e.to_string(),
            }
        }
        Err(RenderError::NoOsMesa(last))
    }
}

/// Sets the offscreen framebuffer size (`vis.global.offwidth/offheight`) a renderer of `model`
/// allocates; needs the only handle to the model.
pub fn set_offscreen_size(model: &mut Arc<Model>, width: usize, height: usize) -> Result<(), RenderError> {
    {
        let m = Arc::get_mut(model).ok_or(RenderError::SharedModel)?;
        // SAFETY: exclusive access (the only `Arc`); plain integer fields of the model.
        unsafe {
            let raw = m.ptr.as_mut();
            raw.vis.global.offwidth = c_int::try_from(width).unwrap_or(c_int::MAX);
            raw.vis.global.offheight = c_int::try_from(height).unwrap_or(c_int::MAX);
        }
    }
    Ok(())
}

/// An offscreen renderer of one model: OSMesa context, MuJoCo scene and GL context, and its own
/// `mjData`. Not `Send`: an OpenGL context is current on the thread that made it.
pub struct Renderer {
    width: usize,
    height: usize,
    scratch: Data,
    scene: Box<sys::mjvScene>,
    context: Box<sys::mjrContext>,
    camera: sys::mjvCamera,
    option: sys::mjvOption,
    /// RGB rows bottom-up, as `mjr_readPixels` gives them.
    pixels: Vec<u8>,
    /// OSMesa's window buffer (RGBA); MuJoCo renders to its own offscreen framebuffer.
    _window: Vec<u8>,
    gl: *mut c_void,
    osmesa: OsMesa,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer").field("width", &self.width).field("height", &self.height).finish()
    }
}

impl Renderer {
    /// A renderer of `width × height` frames of `model`, whose offscreen buffer must be at least
    /// that large (see [`set_offscreen_size`]).
    pub fn new(model: Arc<Model>, width: usize, height: usize, camera: Camera) -> Result<Renderer, RenderError> {
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(RenderError::Size { width, height });
        }
        let (offw, offh) = {
            let g = &model.raw().vis.global;
            (usize::try_from(g.offwidth).unwrap_or(0), usize::try_from(g.offheight).unwrap_or(0))
        };
        if offw < width || offh < height {
            return Err(RenderError::MuJoCo { width: offw, height: offh, reason: "smaller than the frame" });
        }
        // Everything that can fail without a GL context comes first: nothing to undo on error.
        let scratch = Data::new(model.clone())?;
        let osmesa = OsMesa::open()?;
        // SAFETY: OSMesaCreateContextExt with a valid format and no share list.
        let gl = unsafe { (osmesa.create)(OSMESA_RGBA, 24, 8, 0, std::ptr::null_mut()) };
        if gl.is_null() {
            return Err(RenderError::Context("OSMesaCreateContextExt failed"));
        }
        let mut window = vec![0u8; width * height * 4];
        // SAFETY: `gl` is a live context and `window` holds width × height RGBA bytes for as long
        // as the renderer (it is dropped after the context is destroyed, see Drop).
        let ok = unsafe {
            (osmesa.make_current)(gl, window.as_mut_ptr().cast(), GL_UNSIGNED_BYTE, width as c_int, height as c_int)
        };
        if ok == 0 {
            // SAFETY: `gl` came from OSMesaCreateContextExt and is destroyed once.
            unsafe { (osmesa.destroy)(gl) };
            return Err(RenderError::Context("OSMesaMakeCurrent failed"));
        }
        // SAFETY: all-zero is a valid bit pattern for these plain C structs (integers, floats,
        // arrays and raw pointers); the mjv/mjr default and make functions then fill them in.
        let (mut scene, mut context, mut cam, mut option): (
            Box<sys::mjvScene>,
            Box<sys::mjrContext>,
            sys::mjvCamera,
            sys::mjvOption,
        ) = unsafe {
            (Box::new(std::mem::zeroed()), Box::new(std::mem::zeroed()), std::mem::zeroed(), std::mem::zeroed())
        };
        // SAFETY: valid pointers to owned structs; the model is valid; an OpenGL context is
        // current on this thread for mjr_makeContext.
        unsafe {
            sys::mjv_defaultScene(&mut *scene);
            sys::mjv_makeScene(model.as_ptr(), &mut *scene, 2000);
            sys::mjv_defaultCamera(&mut cam);
            sys::mjv_defaultOption(&mut option);
            sys::mjr_defaultContext(&mut *context);
            sys::mjr_makeContext(model.as_ptr(), &mut *context, sys::mjtFontScale__mjFONTSCALE_100 as c_int);
            sys::mjr_setBuffer(sys::mjtFramebuffer__mjFB_OFFSCREEN as c_int, &mut *context);
        }
        let mut r = Renderer {
            width,
            height,
            scratch,
            scene,
            context,
            camera: cam,
            option,
            pixels: vec![0u8; width * height * 3],
            _window: window,
            gl,
            osmesa,
        };
        if r.context.currentBuffer != sys::mjtFramebuffer__mjFB_OFFSCREEN as c_int {
            return Err(RenderError::MuJoCo { width: offw, height: offh, reason: "no offscreen framebuffer" });
        }
        r.set_camera(camera);
        Ok(r)
    }

    /// Points the free camera.
    pub fn set_camera(&mut self, c: Camera) {
        self.camera.type_ = sys::mjtCamera__mjCAMERA_FREE as c_int;
        self.camera.lookat = c.lookat;
        self.camera.distance = c.distance;
        self.camera.azimuth = c.azimuth;
        self.camera.elevation = c.elevation;
    }

    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Renders the state of `data` (of the renderer's model) with each `(site, position)` marker
    /// drawn at `position` and `caption` (left column, right column) in the top-left corner;
    /// returns RGB rows top-down (`width × height × 3` bytes).
    pub fn render(&mut self, data: &Data, markers: &[(usize, [f64; 3])], caption: (&str, &str)) -> &[u8] {
        self.scratch.qpos_mut().copy_from_slice(data.qpos());
        self.scratch.qvel_mut().copy_from_slice(data.qvel());
        self.scratch.mocap_pos_mut().copy_from_slice(data.mocap_pos());
        self.scratch.mocap_quat_mut().copy_from_slice(data.mocap_quat());
        self.scratch.ctrl_mut().copy_from_slice(data.ctrl());
        self.scratch.set_time(data.time());
        self.scratch.forward();
        let model = self.scratch.model().clone();
        let viewport = sys::mjrRect { left: 0, bottom: 0, width: self.width as c_int, height: self.height as c_int };
        let strip = |s: &str| CString::new(s.replace('\0', " ")).unwrap_or_default();
        let (left, right) = (strip(caption.0), strip(caption.1));
        // SAFETY: the model and the renderer's own data are valid and made from it; the scene,
        // option, camera and context are initialised (see `new`) and exclusively borrowed; the
        // GL context is current on this thread (the renderer is not Send); `pixels` holds
        // width × height × 3 bytes for the viewport read.
        unsafe {
            sys::mjv_updateScene(
                model.as_ptr(),
                self.scratch.ptr.as_ptr(),
                &self.option,
                std::ptr::null(),
                &mut self.camera,
                sys::mjtCatBit__mjCAT_ALL as c_int,
                &mut *self.scene,
            );
            let n = usize::try_from(self.scene.ngeom).unwrap_or(0);
            let geoms = std::slice::from_raw_parts_mut(self.scene.geoms, n);
            for g in geoms.iter_mut() {
                if g.objtype != sys::mjtObj__mjOBJ_SITE as c_int {
                    continue;
                }
                if let Some((_, p)) = markers.iter().find(|(site, _)| usize::try_from(g.objid).ok() == Some(*site)) {
                    g.pos = [p[0] as f32, p[1] as f32, p[2] as f32];
                }
            }
            sys::mjr_render(viewport, &mut *self.scene, &*self.context);
            if !caption.0.is_empty() || !caption.1.is_empty() {
                sys::mjr_overlay(
                    sys::mjtFont__mjFONT_NORMAL as c_int,
                    sys::mjtGridPos__mjGRID_TOPLEFT as c_int,
                    viewport,
                    left.as_ptr(),
                    right.as_ptr(),
                    &*self.context,
                );
            }
            sys::mjr_readPixels(self.pixels.as_mut_ptr(), std::ptr::null_mut(), viewport, &*self.context);
        }
        // OpenGL rows are bottom-up.
        let row = self.width * 3;
        for y in 0..self.height / 2 {
            let (top, bottom) = self.pixels.split_at_mut((self.height - 1 - y) * row);
            top[y * row..(y + 1) * row].swap_with_slice(&mut bottom[..row]);
        }
        &self.pixels
    }
}

impl Drop for Renderer {
    fn drop(&mut self) {
        // SAFETY: the scene and context were made in `new` and are freed once, with the GL
        // context still current; then the OSMesa context is destroyed (its window buffer is
        // dropped after this function).
        unsafe {
            sys::mjr_freeContext(&mut *self.context);
            sys::mjv_freeScene(&mut *self.scene);
            (self.osmesa.destroy)(self.gl);
        }
    }
}
