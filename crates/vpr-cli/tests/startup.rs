//! `vpr` starts without libtorch: its static initialisers cost every process that loads it
//! about 0.34 s and 100 MiB, so only `vpr-train` may link it.

use std::process::Command;

#[test]
fn vpr_loads_no_libtorch() {
    // The dynamic loader lists every library it opens under `LD_DEBUG=files`.
    let out = Command::new(env!("CARGO_BIN_EXE_vpr"))
        .arg("--version")
        .env("LD_DEBUG", "files")
        .output()
        .expect("vpr runs");
    assert!(out.status.success());
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        log.contains("libc.so"),
        "the loader's log does not list libc, so it lists nothing: {log}"
    );
    let torch: Vec<&str> = log
        .lines()
        .filter(|line| {
            line.contains("file=") && (line.contains("libtorch") || line.contains("libc10"))
        })
        .collect();
    assert!(torch.is_empty(), "vpr loads libtorch: {torch:#?}");
    assert_eq!(
        String::from_utf8_lossy(&out.stdout),
        concat!("vpr ", env!("CARGO_PKG_VERSION"), "\n")
    );
}
