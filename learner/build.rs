//! Gives the learner's binaries and tests a runpath to libtorch, so they run without
//! LD_LIBRARY_PATH (torch-sys exports its lib folder as DEP_TCH_LIBTORCH_LIB).
fn main() {
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
