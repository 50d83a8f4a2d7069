//! Prints the simulator's throughput as JSON: `cargo run -p fil-sim --release --example bench_sim [SECONDS]`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let secs: f64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(4.0);
    let b = fil_sim::bench(secs)?;
    println!("{}", serde_json::to_string(&b)?);
    Ok(())
}
