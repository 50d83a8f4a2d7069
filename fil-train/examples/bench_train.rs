//! Prints `fil_train::bench` results as JSON: `cargo run -p fil-train --example bench_train -- [H W BATCH THREADS SECONDS]`.

use fil_formats::Sensor;
use fil_train::{bench, Measure, PolicySpec};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: f64| a.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let (h, w, batch, threads, secs) = (
        num(0, 66.0) as u32,
        num(1, 200.0) as u32,
        num(2, 32.0) as usize,
        num(3, 2.0) as usize,
        num(4, 9.0),
    );
    let spec = PolicySpec::pilotnet(Sensor::Rgb, h, w)?;
    let b = bench(&spec, batch, threads, secs, &Measure::ALL)?;
    println!("{}", serde_json::to_string(&b)?);
    Ok(())
}
