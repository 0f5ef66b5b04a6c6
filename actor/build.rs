//! Build script: generates Rust bindings for the MuJoCo 2.2.2 C API with bindgen and links
//! `libmujoco` (Debian's `libmujoco-dev`, installed by `deploy/setup.sh`).
//!
//! The header location can be overridden with `MUJOCO_INCLUDE_DIR` (the directory that contains
//! `mujoco/mujoco.h`) and the library directory with `MUJOCO_LIB_DIR`.

use std::env;
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=MUJOCO_INCLUDE_DIR");
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");

    let include_dir =
        env::var_os("MUJOCO_INCLUDE_DIR").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/usr/include"));
    let header = include_dir.join("mujoco").join("mujoco.h");
    if !header.is_file() {
        eprintln!(
            "error: MuJoCo header {} not found. Install Debian's libmujoco-dev 2.2.2 \
             (run deploy/setup.sh), or set MUJOCO_INCLUDE_DIR to the directory containing mujoco/mujoco.h.",
            header.display()
        );
        std::process::exit(1);
    }
    println!("cargo:rerun-if-changed={}", header.display());

    if let Some(lib_dir) = env::var_os("MUJOCO_LIB_DIR") {
        println!("cargo:rustc-link-search=native={}", PathBuf::from(lib_dir).display());
    }
    println!("cargo:rustc-link-lib=dylib=mujoco");

    let bindings = bindgen::Builder::default()
        .header(header.to_string_lossy())
        .clang_arg(format!("-I{}", include_dir.display()))
        .allowlist_function("mj_loadXML")
        .allowlist_function("mj_deleteModel")
        .allowlist_function("mj_makeData")
        .allowlist_function("mj_deleteData")
        .allowlist_function("mj_resetData")
        .allowlist_function("mj_forward")
        .allowlist_function("mj_step")
        .allowlist_function("mj_name2id")
        .allowlist_function("mj_id2name")
        .allowlist_function("mj_jacSite")
        .allowlist_function("mj_version")
        .allowlist_type("mjModel")
        .allowlist_type("mjData")
        .allowlist_type("mjtObj")
        .allowlist_type("mjtEq")
        .allowlist_type("mjtBias")
        .allowlist_var("mjNEQDATA")
        // Rendering (mujoco/render.rs): MuJoCo's own abstract scene and OpenGL renderer.
        .allowlist_function("mjv_defaultCamera")
        .allowlist_function("mjv_defaultOption")
        .allowlist_function("mjv_defaultScene")
        .allowlist_function("mjv_makeScene")
        .allowlist_function("mjv_freeScene")
        .allowlist_function("mjv_updateScene")
        .allowlist_function("mjr_defaultContext")
        .allowlist_function("mjr_makeContext")
        .allowlist_function("mjr_freeContext")
        .allowlist_function("mjr_setBuffer")
        .allowlist_function("mjr_render")
        .allowlist_function("mjr_overlay")
        .allowlist_function("mjr_readPixels")
        .allowlist_type("mjvScene")
        .allowlist_type("mjvCamera")
        .allowlist_type("mjvOption")
        .allowlist_type("mjvGeom")
        .allowlist_type("mjrContext")
        .allowlist_type("mjrRect")
        .allowlist_type("mjtCatBit")
        .allowlist_type("mjtCamera")
        .allowlist_type("mjtFramebuffer")
        .allowlist_type("mjtFontScale")
        .allowlist_type("mjtFont")
        .allowlist_type("mjtGridPos")
        .derive_default(false)
        .layout_tests(false)
        .generate_comments(false)
        .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()))
        .generate();
    let bindings = match bindings {
        Ok(b) => b,
        Err(e) => {
            eprintln!("error: bindgen failed on {}: {e}", header.display());
            std::process::exit(1);
        }
    };
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap_or_default()).join("mujoco_bindings.rs");
    if let Err(e) = bindings.write_to_file(&out) {
        eprintln!("error: cannot write {}: {e}", out.display());
        std::process::exit(1);
    }
}
