//! MCAP reading in the recorder: the tolerant record scanner, `info`, `replay` (channels and
//! messages) and `repair` (on a scratch file). A file that `repair` writes must itself read
//! back cleanly with `info`.
#![no_main]

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| rescue_grasp_fuzz::fresh_dir("mcap"))
}

fuzz_target!(|data: &[u8]| {
    let mut records = 0usize;
    let _ = recorder::scan::scan(data, |_, _| {
        records += 1;
        ControlFlow::Continue(())
    });
    let input = rescue_grasp_fuzz::write(dir(), "in.mcap", data);
    let _ = recorder::info::info(&input);
    if let Ok((channels, _refused)) = recorder::replay::channels(data, &input) {
        let mut n = 0usize;
        let _ = recorder::replay::for_each_message(data, &channels, |m| {
            n += m.data.len().min(1);
            ControlFlow::Continue(())
        });
    }
    let output = dir().join("out.mcap");
    let _ = std::fs::remove_file(&output);
    if recorder::repair::repair(&input, &output, None).is_ok()
        && let Err(e) = recorder::info::info(&output)
    {
        panic!("repair wrote a file that info cannot read: {e}");
    }
});
