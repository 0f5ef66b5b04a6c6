//! Safe wrapper over the MuJoCo 2.2.2 C API: [`Model`] (a compiled `mjModel`, loaded once and
//! shared read-only between envs through `Arc<Model>`) and [`Data`] (one `mjData` per env).
//!
//! This module is the only place in the crate with `unsafe` code. Every accessor returns a slice
//! whose length comes from the model's sizes, so callers index plain Rust slices.

pub mod render;
mod sys;

use std::ffi::{CStr, CString, c_char, c_int};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::Arc;

/// Number of `eq_data` entries per equality constraint (`mjNEQDATA`, 11 in 2.2.2).
pub const NEQDATA: usize = sys::mjNEQDATA as usize;
/// `mjEQ_WELD`: the equality-constraint type of the Fetch mocap weld.
pub const EQ_WELD: i32 = sys::mjtEq__mjEQ_WELD as i32;

/// The MuJoCo library version, e.g. 222 for 2.2.2.
pub fn version() -> i32 {
    // SAFETY: `mj_version` has no preconditions and only returns a constant.
    unsafe { sys::mj_version() }
}

/// Errors from loading a model, making data or looking names up.
#[derive(Debug, thiserror::Error)]
pub enum MjError {
    #[error("MuJoCo model file {} does not exist", path.display())]
    MissingFile { path: PathBuf },
    #[error("MuJoCo could not load {}: {message}", path.display())]
    Load { path: PathBuf, message: String },
    #[error("invalid MuJoCo model path {}: {reason}", path.display())]
    InvalidPath { path: PathBuf, reason: &'static str },
    #[error("mj_makeData failed for {}", path.display())]
    MakeData { path: PathBuf },
    #[error("model {} has no {kind} named `{name}`", model.display())]
    NotFound { model: PathBuf, kind: &'static str, name: String },
    #[error("buffer for {what} has {got} values, expected {expected}")]
    BufferSize { what: &'static str, got: usize, expected: usize },
    #[error("{kind} id {id} out of range: model {} has {count}", model.display())]
    OutOfRange { model: PathBuf, kind: &'static str, id: usize, count: usize },
}

/// Object kinds that can be looked up by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjKind {
    Body,
    Joint,
    Site,
    Actuator,
}

impl ObjKind {
    fn raw(self) -> c_int {
        let o = match self {
            ObjKind::Body => sys::mjtObj__mjOBJ_BODY,
            ObjKind::Joint => sys::mjtObj__mjOBJ_JOINT,
            ObjKind::Site => sys::mjtObj__mjOBJ_SITE,
            ObjKind::Actuator => sys::mjtObj__mjOBJ_ACTUATOR,
        };
        o as c_int
    }

    fn label(self) -> &'static str {
        match self {
            ObjKind::Body => "body",
            ObjKind::Joint => "joint",
            ObjKind::Site => "site",
            ObjKind::Actuator => "actuator",
        }
    }
}

/// Builds a slice from a MuJoCo array pointer.
///
/// # Safety
/// `p` must point to at least `n` initialised `T`s that stay valid and unaliased by writers for
/// `'a`, or `n` must be 0.
unsafe fn slice<'a, T>(p: *const T, n: usize) -> &'a [T] {
    if n == 0 || p.is_null() {
        &[]
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts(p, n) }
    }
}

/// Mutable counterpart of [`slice`].
///
/// # Safety
/// As for [`slice`], and nothing else may access the array during `'a`.
unsafe fn slice_mut<'a, T>(p: *mut T, n: usize) -> &'a mut [T] {
    if n == 0 || p.is_null() {
        &mut []
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(p, n) }
    }
}

fn usize_of(n: c_int) -> usize {
    usize::try_from(n).unwrap_or(0)
}

/// A compiled MuJoCo model (`mjModel`), owned.
///
/// Load it once per process and task, then share it as `Arc<Model>`: every [`Data`] keeps an
/// `Arc` to the model it was made from.
pub struct Model {
    ptr: NonNull<sys::mjModel>,
    path: PathBuf,
}

// SAFETY: `Model` owns its `mjModel` exclusively (no other handle to the pointer exists), and the
// `mjModel` holds no thread-affine state: it is a plain struct of sizes plus heap arrays allocated
// by MuJoCo. Through `&Model` this wrapper only reads the struct, and the MuJoCo functions it
// passes the model to (`mj_step`, `mj_forward`, `mj_resetData`, `mj_jacSite`, `mj_name2id`,
// `mj_id2name`, `mj_makeData`) take `const mjModel*` and never write to it; MuJoCo documents
// sharing one model between threads that each own an `mjData` as supported. The only mutation,
// [`Model::reset_mocap_welds`], needs `&mut Model`, so the borrow checker rules out concurrent
// access (once shared through `Arc`, it is reachable only via `Arc::get_mut`, i.e. unshared).
// Moving the owner to another thread is likewise fine, so `Model` is both `Send` and `Sync`.
unsafe impl Send for Model {}
// SAFETY: see the `Send` impl above; `&Model` gives read-only access only.
unsafe impl Sync for Model {}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: `ptr` came from `mj_loadXML`, is owned by us and is freed exactly once. Every
        // `Data` holds an `Arc<Model>`, so no `mjData` made from it outlives this call.
        unsafe { sys::mj_deleteModel(self.ptr.as_ptr()) }
    }
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("path", &self.path)
            .field("nq", &self.nq())
            .field("nv", &self.nv())
            .field("nu", &self.nu())
            .finish()
    }
}

impl Model {
    /// Loads and compiles an MJCF (or URDF) file with `mj_loadXML`.
    ///
    /// A missing file gives [`MjError::MissingFile`]; a file MuJoCo rejects gives
    /// [`MjError::Load`] with MuJoCo's message (newlines folded into spaces) and the path.
    pub fn load(path: &Path) -> Result<Model, MjError> {
        if !path.is_file() {
            return Err(MjError::MissingFile { path: path.to_path_buf() });
        }
        let Some(s) = path.to_str() else {
            return Err(MjError::InvalidPath { path: path.to_path_buf(), reason: "not valid UTF-8" });
        };
        let Ok(c_path) = CString::new(s) else {
            return Err(MjError::InvalidPath { path: path.to_path_buf(), reason: "contains a NUL byte" });
        };
        let mut err = [0 as c_char; 1000];
        // SAFETY: `c_path` is a valid NUL-terminated string, the VFS may be NULL, and `err` is a
        // writable buffer of exactly the size we pass.
        let raw = unsafe { sys::mj_loadXML(c_path.as_ptr(), std::ptr::null(), err.as_mut_ptr(), err.len() as c_int) };
        match NonNull::new(raw) {
            Some(ptr) => Ok(Model { ptr, path: path.to_path_buf() }),
            None => {
                // SAFETY: MuJoCo writes a NUL-terminated message into `err` (zero-initialised,
                // so it is terminated even if MuJoCo wrote nothing).
                let msg = unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy();
                let message = msg.split_whitespace().collect::<Vec<_>>().join(" ");
                let message = if message.is_empty() { "unknown error".to_string() } else { message };
                Err(MjError::Load { path: path.to_path_buf(), message })
            }
        }
    }

    /// The file the model was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn raw(&self) -> &sys::mjModel {
        // SAFETY: `ptr` is a valid `mjModel` for the lifetime of `self`.
        unsafe { self.ptr.as_ref() }
    }

    fn as_ptr(&self) -> *const sys::mjModel {
        self.ptr.as_ptr()
    }

    pub fn nq(&self) -> usize {
        usize_of(self.raw().nq)
    }
    pub fn nv(&self) -> usize {
        usize_of(self.raw().nv)
    }
    pub fn nu(&self) -> usize {
        usize_of(self.raw().nu)
    }
    pub fn nmocap(&self) -> usize {
        usize_of(self.raw().nmocap)
    }
    pub fn nsite(&self) -> usize {
        usize_of(self.raw().nsite)
    }
    pub fn nbody(&self) -> usize {
        usize_of(self.raw().nbody)
    }
    pub fn njnt(&self) -> usize {
        usize_of(self.raw().njnt)
    }
    pub fn neq(&self) -> usize {
        usize_of(self.raw().neq)
    }
    /// `opt.timestep`.
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }

    /// The id of the object of `kind` called `name`.
    pub fn id(&self, kind: ObjKind, name: &str) -> Result<usize, MjError> {
        let not_found = || MjError::NotFound { model: self.path.clone(), kind: kind.label(), name: name.to_string() };
        let c_name = CString::new(name).map_err(|_| not_found())?;
        // SAFETY: the model is valid and `c_name` is NUL-terminated.
        let id = unsafe { sys::mj_name2id(self.as_ptr(), kind.raw(), c_name.as_ptr()) };
        usize::try_from(id).map_err(|_| not_found())
    }

    pub fn joint_id(&self, name: &str) -> Result<usize, MjError> {
        self.id(ObjKind::Joint, name)
    }
    pub fn site_id(&self, name: &str) -> Result<usize, MjError> {
        self.id(ObjKind::Site, name)
    }
    pub fn body_id(&self, name: &str) -> Result<usize, MjError> {
        self.id(ObjKind::Body, name)
    }

    /// The name of joint `id` (`None` if it has none or `id` is out of range).
    pub fn joint_name(&self, id: usize) -> Option<&str> {
        if id >= self.njnt() {
            return None;
        }
        let id = c_int::try_from(id).ok()?;
        // SAFETY: valid model and in-range id; the returned pointer (or NULL) points into the
        // model's `names` buffer, which lives as long as `self`.
        let p = unsafe { sys::mj_id2name(self.as_ptr(), ObjKind::Joint.raw(), id) };
        if p.is_null() {
            return None;
        }
        // SAFETY: non-NULL pointers from `mj_id2name` are NUL-terminated strings in `names`.
        unsafe { CStr::from_ptr(p) }.to_str().ok()
    }

    /// `jnt_qposadr` (njnt).
    pub fn jnt_qposadr(&self) -> &[i32] {
        // SAFETY: MuJoCo allocates `jnt_qposadr` with `njnt` entries for the model's lifetime.
        unsafe { slice(self.raw().jnt_qposadr, self.njnt()) }
    }
    /// `jnt_dofadr` (njnt).
    pub fn jnt_dofadr(&self) -> &[i32] {
        // SAFETY: `njnt` entries.
        unsafe { slice(self.raw().jnt_dofadr, self.njnt()) }
    }
    /// `body_mocapid` (nbody): the mocap index of each body, −1 for non-mocap bodies.
    pub fn body_mocapid(&self) -> &[i32] {
        // SAFETY: `nbody` entries.
        unsafe { slice(self.raw().body_mocapid, self.nbody()) }
    }
    /// `eq_type` (neq).
    pub fn eq_type(&self) -> &[i32] {
        // SAFETY: `neq` entries.
        unsafe { slice(self.raw().eq_type, self.neq()) }
    }
    /// `eq_obj1id` (neq).
    pub fn eq_obj1id(&self) -> &[i32] {
        // SAFETY: `neq` entries.
        unsafe { slice(self.raw().eq_obj1id, self.neq()) }
    }
    /// `eq_obj2id` (neq).
    pub fn eq_obj2id(&self) -> &[i32] {
        // SAFETY: `neq` entries.
        unsafe { slice(self.raw().eq_obj2id, self.neq()) }
    }
    /// `eq_data` (neq × [`NEQDATA`]), row-major.
    pub fn eq_data(&self) -> &[f64] {
        // SAFETY: `neq * mjNEQDATA` entries.
        unsafe { slice(self.raw().eq_data, self.neq() * NEQDATA) }
    }
    /// `actuator_biastype` (nu).
    pub fn actuator_biastype(&self) -> &[i32] {
        // SAFETY: `nu` entries.
        unsafe { slice(self.raw().actuator_biastype, self.nu()) }
    }
    /// `actuator_trnid` (nu × 2), row-major.
    pub fn actuator_trnid(&self) -> &[i32] {
        // SAFETY: `nu * 2` entries.
        unsafe { slice(self.raw().actuator_trnid, self.nu() * 2) }
    }
    /// `actuator_ctrlrange` (nu × 2), row-major `[lo, hi]`.
    pub fn actuator_ctrlrange(&self) -> &[f64] {
        // SAFETY: `nu * 2` entries.
        unsafe { slice(self.raw().actuator_ctrlrange, self.nu() * 2) }
    }

    /// gymnasium-robotics' `reset_mocap_welds`: for every weld constraint, sets
    /// `eq_data[i][0..7] = [0,0,0, 0,0,0, 1]` (anchor 0, relative position 0, quaternion w = 1;
    /// entries 7–10 keep their compiled values). Idempotent; call it before sharing the model.
    pub fn reset_mocap_welds(&mut self) {
        let neq = self.neq();
        let raw = self.ptr.as_ptr();
        // SAFETY: `&mut self` guarantees exclusive access to the model; `eq_type` has `neq`
        // entries and `eq_data` has `neq * mjNEQDATA` entries.
        let (types, data) = unsafe {
            let types = slice((*raw).eq_type, neq).to_vec();
            (types, slice_mut((*raw).eq_data, neq * NEQDATA))
        };
        for (i, &t) in types.iter().enumerate() {
            if t == EQ_WELD {
                data[i * NEQDATA..i * NEQDATA + 7].copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
            }
        }
    }
}

/// The simulation state of one env (`mjData`), owned, tied to its model.
pub struct Data {
    ptr: NonNull<sys::mjData>,
    model: Arc<Model>,
}

// SAFETY: `Data` owns its `mjData` exclusively; MuJoCo keeps no thread-local state in it, so it
// may move between threads. The model it references is `Sync` (see above). `Data` is not `Sync`.
unsafe impl Send for Data {}

impl Drop for Data {
    fn drop(&mut self) {
        // SAFETY: `ptr` came from `mj_makeData`, is owned by us and is freed exactly once.
        unsafe { sys::mj_deleteData(self.ptr.as_ptr()) }
    }
}

impl std::fmt::Debug for Data {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Data").field("model", &self.model.path).field("time", &self.time()).finish()
    }
}

macro_rules! data_array {
    ($(#[$doc:meta])* $get:ident, $get_mut:ident, $field:ident, $len:expr) => {
        $(#[$doc])*
        pub fn $get(&self) -> &[f64] {
            let n = $len(&*self.model);
            // SAFETY: `mj_makeData` allocates this array with exactly this many entries (a
            // function of the model sizes) for the lifetime of the `mjData`; `&self` excludes
            // writers.
            unsafe { slice(self.raw().$field, n) }
        }
        $(#[$doc])*
        pub fn $get_mut(&mut self) -> &mut [f64] {
            let n = $len(&*self.model);
            // SAFETY: as above; `&mut self` gives exclusive access.
            unsafe { slice_mut(self.ptr.as_mut().$field, n) }
        }
    };
    ($(#[$doc:meta])* $get:ident, $field:ident, $len:expr) => {
        $(#[$doc])*
        pub fn $get(&self) -> &[f64] {
            let n = $len(&*self.model);
            // SAFETY: as for the mutable-pair variant.
            unsafe { slice(self.raw().$field, n) }
        }
    };
}

impl Data {
    /// `mj_makeData` for `model`.
    pub fn new(model: Arc<Model>) -> Result<Data, MjError> {
        // SAFETY: the model is valid; `mj_makeData` returns NULL on failure.
        let raw = unsafe { sys::mj_makeData(model.as_ptr()) };
        match NonNull::new(raw) {
            Some(ptr) => Ok(Data { ptr, model }),
            None => Err(MjError::MakeData { path: model.path.clone() }),
        }
    }

    /// The model this data was made from.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    fn raw(&self) -> &sys::mjData {
        // SAFETY: `ptr` is a valid `mjData` for the lifetime of `self`.
        unsafe { self.ptr.as_ref() }
    }

    /// `mj_resetData`: the model's default state (qpos0, zero velocities, ctrl, warm-start;
    /// mocap bodies back to their model pose).
    pub fn reset(&mut self) {
        // SAFETY: valid model and data made from it; `&mut self` gives exclusive access.
        unsafe { sys::mj_resetData(self.model.as_ptr(), self.ptr.as_ptr()) }
    }

    /// `mj_forward`.
    pub fn forward(&mut self) {
        // SAFETY: as for `reset`.
        unsafe { sys::mj_forward(self.model.as_ptr(), self.ptr.as_ptr()) }
    }

    /// One `mj_step`.
    pub fn step(&mut self) {
        // SAFETY: as for `reset`.
        unsafe { sys::mj_step(self.model.as_ptr(), self.ptr.as_ptr()) }
    }

    /// `d.time`.
    pub fn time(&self) -> f64 {
        self.raw().time
    }

    pub fn set_time(&mut self, t: f64) {
        // SAFETY: exclusive access through `&mut self`.
        unsafe { self.ptr.as_mut().time = t }
    }

    data_array!(
        /// `qpos` (nq).
        qpos, qpos_mut, qpos, Model::nq
    );
    data_array!(
        /// `qvel` (nv).
        qvel, qvel_mut, qvel, Model::nv
    );
    data_array!(
        /// `ctrl` (nu).
        ctrl, ctrl_mut, ctrl, Model::nu
    );
    data_array!(
        /// `mocap_pos` (nmocap × 3).
        mocap_pos, mocap_pos_mut, mocap_pos, |m: &Model| m.nmocap() * 3
    );
    data_array!(
        /// `mocap_quat` (nmocap × 4, w x y z).
        mocap_quat, mocap_quat_mut, mocap_quat, |m: &Model| m.nmocap() * 4
    );
    data_array!(
        /// `site_xpos` (nsite × 3).
        site_xpos, site_xpos, |m: &Model| m.nsite() * 3
    );
    data_array!(
        /// `site_xmat` (nsite × 9, row-major 3×3).
        site_xmat, site_xmat, |m: &Model| m.nsite() * 9
    );
    data_array!(
        /// `xpos` (nbody × 3).
        xpos, xpos, |m: &Model| m.nbody() * 3
    );
    data_array!(
        /// `xquat` (nbody × 4).
        xquat, xquat, |m: &Model| m.nbody() * 4
    );

    /// `mj_jacSite`: the translational (`jacp`) and rotational (`jacr`) Jacobians of site `site`,
    /// each 3 × nv row-major, from the kinematics currently in the data.
    pub fn jac_site(&self, site: usize, jacp: &mut [f64], jacr: &mut [f64]) -> Result<(), MjError> {
        let nv = self.model.nv();
        let nsite = self.model.nsite();
        if site >= nsite {
            return Err(MjError::OutOfRange { model: self.model.path.clone(), kind: "site", id: site, count: nsite });
        }
        if jacp.len() != 3 * nv {
            return Err(MjError::BufferSize { what: "jacp", got: jacp.len(), expected: 3 * nv });
        }
        if jacr.len() != 3 * nv {
            return Err(MjError::BufferSize { what: "jacr", got: jacr.len(), expected: 3 * nv });
        }
        let site = c_int::try_from(site).map_err(|_| MjError::OutOfRange {
            model: self.model.path.clone(),
            kind: "site",
            id: site,
            count: nsite,
        })?;
        // SAFETY: valid model/data, in-range site id, and two output buffers of 3·nv doubles.
        // `mj_jacSite` only reads the data.
        unsafe { sys::mj_jacSite(self.model.as_ptr(), self.ptr.as_ptr(), jacp.as_mut_ptr(), jacr.as_mut_ptr(), site) }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn version_is_2_2_2() {
        assert_eq!(version(), 222);
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = Model::load(Path::new("/nonexistent/dir/robot.xml")).unwrap_err();
        assert!(matches!(e, MjError::MissingFile { .. }));
        assert!(e.to_string().contains("/nonexistent/dir/robot.xml"), "{e}");
    }

    #[test]
    fn corrupt_xml_gives_mujoco_message_and_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.xml");
        std::fs::write(&p, "<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody>").unwrap();
        let e = Model::load(&p).unwrap_err();
        let s = e.to_string();
        assert!(matches!(e, MjError::Load { .. }), "{s}");
        assert!(s.contains("bad.xml"), "{s}");
        assert!(!s.contains('\n'), "{s}");
    }

    #[test]
    fn tiny_model_steps_and_looks_up_names() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("tiny.xml");
        std::fs::write(
            &p,
            r#"<mujoco><worldbody><body name="b" pos="0 0 1"><joint name="j" type="slide" axis="0 0 1"/>
               <geom size="0.1" mass="1"/><site name="s"/></body></worldbody></mujoco>"#,
        )
        .unwrap();
        let m = Arc::new(Model::load(&p).unwrap());
        assert_eq!((m.nq(), m.nv(), m.nu(), m.nsite()), (1, 1, 0, 1));
        assert_eq!(m.joint_id("j").unwrap(), 0);
        assert_eq!(m.joint_name(0), Some("j"));
        let e = m.site_id("nope").unwrap_err().to_string();
        assert!(e.contains("site") && e.contains("nope") && e.contains("tiny.xml"), "{e}");
        let mut d = Data::new(m.clone()).unwrap();
        d.forward();
        assert_eq!(d.site_xpos(), &[0.0, 0.0, 1.0]);
        for _ in 0..10 {
            d.step();
        }
        assert!(d.qvel()[0] < 0.0, "falls under gravity");
        assert!((d.time() - 10.0 * m.timestep()).abs() < 1e-12);
        let (mut jp, mut jr) = (vec![0.0; 3], vec![0.0; 3]);
        d.jac_site(0, &mut jp, &mut jr).unwrap();
        assert_eq!(jp, [0.0, 0.0, 1.0]);
        assert!(d.jac_site(0, &mut [0.0; 2], &mut jr).is_err());
        assert!(d.jac_site(5, &mut jp, &mut jr).is_err());
    }
}
