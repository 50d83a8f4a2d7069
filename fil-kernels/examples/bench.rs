//! PilotNet training / inference throughput with fil-kernels' conv2d and with candle's stock conv2d.
//!
//! `cargo run --release -p fil-kernels --example bench -- [--size 66x200] [--batch 32]
//! [--seconds 3] [--only fil|stock] [--profile] [--json]`
//!
//! Thread count: rayon's (`RAYON_NUM_THREADS`, default all cores).

use fil_kernels::bench::{bench_infer, bench_pilotnet, bench_train, profile_conv_layers, ConvImpl};
use std::process::ExitCode;

struct Args {
    height: usize,
    width: usize,
    batch: usize,
    seconds: f64,
    only: Option<ConvImpl>,
    profile: bool,
    json: bool,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        height: 66,
        width: 200,
        batch: 32,
        seconds: 3.0,
        only: None,
        profile: false,
        json: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        match flag.as_str() {
            "--size" => {
                let v = value()?;
                let (h, w) = v
                    .split_once('x')
                    .ok_or(format!("--size wants HxW, got {v}"))?;
                a.height = h.parse().map_err(|e| format!("--size {v}: {e}"))?;
                a.width = w.parse().map_err(|e| format!("--size {v}: {e}"))?;
            }
            "--batch" => a.batch = value()?.parse().map_err(|e| format!("--batch: {e}"))?,
            "--seconds" => a.seconds = value()?.parse().map_err(|e| format!("--seconds: {e}"))?,
            "--only" => {
                a.only = Some(match value()?.as_str() {
                    "fil" => ConvImpl::Fil,
                    "stock" => ConvImpl::CandleStock,
                    other => return Err(format!("--only fil|stock, got {other}")),
                })
            }
            "--profile" => a.profile = true,
            "--json" => a.json = true,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

fn fmt(r: &candle_core::Result<f64>) -> String {
    match r {
        Ok(v) => format!("{v:.1}"),
        Err(_) => "null".to_string(),
    }
}

fn run(a: &Args) -> Result<(), String> {
    let (h, w, n, s) = (a.height, a.width, a.batch, a.seconds);
    let threads = rayon::current_num_threads();
    let mut lines = Vec::new();
    for imp in [ConvImpl::Fil, ConvImpl::CandleStock] {
        if a.only.is_some_and(|o| o != imp) {
            continue;
        }
        let name = match imp {
            ConvImpl::Fil => "fil",
            ConvImpl::CandleStock => "candle_stock",
        };
        let (train, infer, infer1) = if imp == ConvImpl::Fil {
            let r = bench_pilotnet(h, w, n, s).map_err(|e| e.to_string())?;
            (
                Ok(r.train_samples_per_s),
                Ok(r.infer_samples_per_s),
                Ok(r.infer1_frames_per_s),
            )
        } else {
            // candle's conv2d backward fails on some sizes; report null there.
            (
                bench_train(h, w, n, s, imp),
                bench_infer(h, w, n, s, imp),
                bench_infer(h, w, 1, s, imp),
            )
        };
        if let Err(e) = &train {
            eprintln!(
                "{name}: training failed: {}",
                e.to_string().lines().next().unwrap_or("")
            );
        }
        lines.push(format!(
            "{{\"impl\":\"{name}\",\"size\":\"{h}x{w}\",\"batch\":{n},\"threads\":{threads},\"train_samples_per_s\":{},\"infer_samples_per_s\":{},\"infer1_frames_per_s\":{}}}",
            fmt(&train),
            fmt(&infer),
            fmt(&infer1)
        ));
        if !a.json {
            println!(
                "{name:>13} {h}x{w} batch {n}, {threads} threads: train {} samples/s, infer {} samples/s, infer1 {} frames/s",
                fmt(&train),
                fmt(&infer),
                fmt(&infer1)
            );
        }
    }
    if a.json {
        for l in &lines {
            println!("{l}");
        }
    }
    if a.profile {
        let prof = profile_conv_layers(h, w, n, 31).map_err(|e| e.to_string())?;
        let (mut f, mut b) = (0.0, 0.0);
        for (i, p) in prof.iter().enumerate() {
            let g = p.geometry;
            println!(
                "conv{} {}x{}x{} -> {}x{}x{} k{} s{} p{}: forward {:.2} ms ({:.1} GFLOP/s), backward {:.2} ms",
                i + 1, g.c, g.h, g.w, g.o, g.oh, g.ow, g.k, g.stride, g.padding, p.forward_ms, p.forward_gflops, p.backward_ms
            );
            f += p.forward_ms;
            b += p.backward_ms;
        }
        println!("conv total: forward {f:.2} ms, backward {b:.2} ms per batch of {n}");
    }
    Ok(())
}

fn main() -> ExitCode {
    match parse().and_then(|a| run(&a)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("bench: {e}");
            ExitCode::FAILURE
        }
    }
}
