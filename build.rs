//! Builds the test stand-in for OpenHaptics' libHD (tests/hd_stub/hd_stub.c) as shared libraries
//! the OpenHaptics backend can load by path: `libhd_stub.so` and `libhd_stub_incomplete.so`
//! (without `hdScheduleAsynchronous`). Their paths reach the tests as `TELETWIN_HD_STUB` and
//! `TELETWIN_HD_STUB_INCOMPLETE`. The C compiler is the one the `cc` crate finds.

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let src = "tests/hd_stub/hd_stub.c";
    println!("cargo:rerun-if-changed={src}");
    println!("cargo:rerun-if-changed=build.rs");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let compiler = cc::Build::new().get_compiler();
    for (name, extra) in [
        ("libhd_stub.so", None),
        ("libhd_stub_incomplete.so", Some("-DSTUB_OMIT_SCHEDULE")),
    ] {
        let lib = out.join(name);
        let mut cmd = compiler.to_command();
        cmd.args(["-shared", "-fPIC", "-O2", "-o"])
            .arg(&lib)
            .arg(src);
        if let Some(flag) = extra {
            cmd.arg(flag);
        }
        cmd.args(["-lm", "-lpthread"]);
        let status = run(cmd);
        if !status {
            println!(
                "cargo:warning=could not build the libHD stand-in ({name}); its tests will fail"
            );
        }
        let var = if extra.is_some() {
            "TELETWIN_HD_STUB_INCOMPLETE"
        } else {
            "TELETWIN_HD_STUB"
        };
        println!("cargo:rustc-env={var}={}", lib.display());
    }
}

fn run(mut cmd: Command) -> bool {
    matches!(cmd.status(), Ok(s) if s.success())
}
