//! Times the tracker's hot paths in one process (the same run as `boothcap bench tracker`):
//! `cargo run --release -p boothcap-vision --example bench_tracker`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let inputs = boothcap_vision::bench::inputs();
    let t = boothcap_vision::bench::run(&inputs, 30, |step| eprintln!("timing {step}…"))?;
    println!("{t:?}");
    Ok(())
}
