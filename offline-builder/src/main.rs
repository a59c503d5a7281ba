//! plumb-build: the workstation pipeline that turns SLAM keyframes and a 3DGS map into one
//! deployable map bundle. Everything lives in the library (src/lib.rs); this only runs it.

fn main() -> std::process::ExitCode {
    plumb_offline_builder::main()
}
