//! Fuzz target: the robot-program checkers and move readers of `boothcap-formats` (ABB RAPID,
//! KUKA KRL `.src`/`.dat`, FANUC TP `.ls`, UR URScript), which read back what the exports
//! wrote. Any text gives a summary and moves or an error, never a panic. NUL bytes split the
//! input into files: KRL takes the first two as `.src` and `.dat`, FANUC each as one `.ls`
//! (named as its `/PROG` line says, so the name check passes and the reader goes on).
#![no_main]

use boothcap_formats::{fanuc, krl, rapid, urscript};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let text = String::from_utf8_lossy(bytes);
    let _ = rapid::check_rapid(&text);
    let _ = rapid::read_rapid_moves(&text);
    let _ = urscript::check_urscript(&text);
    let _ = urscript::read_urscript_moves(&text);

    let parts: Vec<&str> = text.split('\0').collect();
    let (src, dat) = (parts[0], parts.get(1).copied().unwrap_or(""));
    let _ = krl::check_krl(src, dat);
    let _ = krl::read_krl_moves(src, dat);

    let files: Vec<fanuc::TpFile> = parts
        .iter()
        .map(|part| fanuc::TpFile {
            name: part
                .lines()
                .find_map(|l| l.trim().strip_prefix("/PROG"))
                .and_then(|rest| rest.split_whitespace().next())
                .unwrap_or("MAIN")
                .to_owned(),
            text: (*part).to_owned(),
        })
        .collect();
    let _ = fanuc::check_fanuc(&files);
    let _ = fanuc::read_fanuc_moves(&files);
});
