//! Links the camera libraries of the enabled features (nothing for the default build).
fn main() {
    if std::env::var_os("CARGO_FEATURE_OPENNI").is_some() {
        println!("cargo:rustc-link-lib=dylib=OpenNI2");
    }
    if std::env::var_os("CARGO_FEATURE_FREENECT").is_some() {
        println!("cargo:rustc-link-lib=dylib=freenect");
    }
}
