//! Forward and gradient checks of [`crate::conv2d_act`] against candle's own conv2d.
//!
//! The reference pads explicitly and crops the input to the part the kernel reaches, so candle's
//! conv2d runs with padding 0 on a size where its backward is correct; every shape is then
//! comparable, including those that trip candle 0.11's backward.

use crate::bench::noise;
use crate::{conv2d_act, Activation};
use candle_core::{DType, Device, Tensor, Var};

fn tensor(shape: &[usize], seed: u64) -> Tensor {
    let len = shape.iter().product();
    Tensor::from_vec(noise(len, seed), shape, &Device::Cpu).unwrap()
}

/// candle reference: zero-pad, crop to the reachable extent, conv2d, bias, activation.
fn reference(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    s: usize,
    p: usize,
    act: Activation,
) -> Tensor {
    let (_, _, h, wd) = x.dims4().unwrap();
    let k = w.dims()[2];
    let oh = (h + 2 * p - k) / s + 1;
    let ow = (wd + 2 * p - k) / s + 1;
    let xp = x
        .pad_with_zeros(2, p, p)
        .unwrap()
        .pad_with_zeros(3, p, p)
        .unwrap();
    let xp = xp
        .narrow(2, 0, (oh - 1) * s + k)
        .unwrap()
        .narrow(3, 0, (ow - 1) * s + k)
        .unwrap();
    let mut y = xp.conv2d(w, 0, s, 1, 1).unwrap();
    if let Some(b) = b {
        y = y
            .broadcast_add(&b.reshape((1, b.dims()[0], 1, 1)).unwrap())
            .unwrap();
    }
    match act {
        Activation::Identity => y,
        Activation::Elu => y.elu(1.0).unwrap(),
    }
}

/// max |a - b| / max(max |b|, 1e-3)
fn rel_err(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .zip(&b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    diff / scale
}

/// (batch, in channels, height, width, out channels, kernel, stride, padding)
type Case = (usize, usize, usize, usize, usize, usize, usize, usize);

fn check(case: Case, act: Activation, bias: bool, track_input: bool) {
    let (n, c, h, wd, o, k, s, p) = case;
    let seed = (n * 131 + c * 31 + h * 7 + wd * 3 + k + s * 5 + p) as u64;
    let x = Var::from_tensor(&tensor(&[n, c, h, wd], seed)).unwrap();
    let w = Var::from_tensor(&(tensor(&[o, c, k, k], seed + 1) * 0.3).unwrap()).unwrap();
    let b = Var::from_tensor(&tensor(&[o], seed + 2)).unwrap();
    let xin: Tensor = if track_input {
        x.as_tensor().clone()
    } else {
        x.as_tensor().detach()
    };
    let bopt = bias.then(|| b.as_tensor());
    let ours = conv2d_act(&xin, &w, bopt, s, p, act).unwrap();
    let refr = reference(&xin, &w, bopt, s, p, act);
    let tag = format!("{case:?} {act:?} bias={bias} track_input={track_input}");
    let e = rel_err(&ours, &refr);
    assert!(e <= 1e-4, "forward {tag}: {e}");

    // A loss that weighs every output differently.
    let r = tensor(ours.dims(), seed + 3);
    let g_ours = (&ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
    let g_ref = (&refr * &r).unwrap().sum_all().unwrap().backward().unwrap();
    let e = rel_err(g_ours.get(&w).unwrap(), g_ref.get(&w).unwrap());
    assert!(e <= 1e-4, "weight grad {tag}: {e}");
    if bias {
        let e = rel_err(g_ours.get(&b).unwrap(), g_ref.get(&b).unwrap());
        assert!(e <= 1e-4, "bias grad {tag}: {e}");
    } else {
        assert!(g_ours.get(&b).is_none());
    }
    if track_input {
        let e = rel_err(g_ours.get(&x).unwrap(), g_ref.get(&x).unwrap());
        assert!(e <= 1e-4, "input grad {tag}: {e}");
    } else {
        assert!(g_ours.get(&x).is_none(), "untracked input got a gradient");
    }
}

const CASES: &[Case] = &[
    (1, 2, 7, 9, 3, 3, 1, 0),
    (1, 3, 8, 11, 4, 3, 1, 1),
    (32, 2, 9, 10, 3, 5, 2, 0),
    (32, 3, 11, 13, 2, 5, 2, 1),
    (32, 2, 7, 6, 3, 3, 1, 1),
    (1, 2, 12, 17, 3, 5, 2, 1),
    (3, 2, 6, 7, 3, 1, 1, 0),
    (2, 3, 7, 7, 2, 3, 2, 1),
    (2, 1, 5, 5, 2, 5, 1, 0),
    (1, 2, 9, 31, 5, 3, 3, 1),
];

#[test]
fn matches_candle_without_activation() {
    for &case in CASES {
        check(case, Activation::Identity, true, true);
        check(case, Activation::Identity, false, true);
    }
}

#[test]
fn matches_candle_with_fused_elu() {
    for &case in CASES {
        check(case, Activation::Elu, true, true);
        check(case, Activation::Elu, false, false);
    }
}

#[test]
fn untracked_input_gets_no_gradient() {
    for &case in &CASES[..4] {
        check(case, Activation::Elu, true, false);
    }
}

#[test]
fn candle_bug_shape_works_forward_and_backward() {
    // (66 - 5) % 2 != 0 and (200 - 5) % 2 != 0: candle 0.11's own backward fails here.
    check((2, 3, 66, 200, 8, 5, 2, 0), Activation::Elu, true, true);
    check((1, 3, 66, 200, 8, 5, 2, 0), Activation::Elu, true, false);
    check(
        (32, 3, 66, 200, 4, 5, 2, 0),
        Activation::Identity,
        true,
        false,
    );
}

#[test]
fn chained_layers_propagate_gradients() {
    // Two layers: the first one's input gradient is skipped, its weight gradient still flows
    // through the second layer's input gradient.
    let x = tensor(&[4, 3, 20, 23], 7);
    let w1 = Var::from_tensor(&(tensor(&[5, 3, 5, 5], 8) * 0.2).unwrap()).unwrap();
    let w2 = Var::from_tensor(&(tensor(&[6, 5, 3, 3], 9) * 0.2).unwrap()).unwrap();
    let b1 = Var::from_tensor(&tensor(&[5], 10)).unwrap();
    let ours = crate::conv2d_elu(
        &crate::conv2d_elu(&x, &w1, Some(&b1), 2, 0).unwrap(),
        &w2,
        None,
        1,
        1,
    )
    .unwrap();
    let refr = reference(
        &reference(&x, &w1, Some(&b1), 2, 0, Activation::Elu),
        &w2,
        None,
        1,
        1,
        Activation::Elu,
    );
    assert!(rel_err(&ours, &refr) <= 1e-4);
    let go = ours.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    let gr = refr.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    for v in [&w1, &w2, &b1] {
        let e = rel_err(go.get(v).unwrap(), gr.get(v).unwrap());
        assert!(e <= 1e-4, "{e}");
    }
}

#[test]
fn rejects_bad_arguments() {
    let x = tensor(&[1, 3, 8, 8], 1);
    let w = tensor(&[2, 3, 3, 3], 2);
    assert!(crate::conv2d(&x, &tensor(&[2, 4, 3, 3], 3), None, 1, 0).is_err());
    assert!(crate::conv2d(&x, &w, Some(&tensor(&[3], 4)), 1, 0).is_err());
    assert!(crate::conv2d(&x, &w, None, 0, 0).is_err());
    assert!(crate::conv2d(&tensor(&[1, 3, 2, 2], 5), &w, None, 1, 0).is_err());
    assert!(crate::conv2d(&x.to_dtype(DType::F64).unwrap(), &w, None, 1, 0).is_err());
    // Non-contiguous input is fine: it is made contiguous first.
    let xt = x.transpose(2, 3).unwrap();
    let y = crate::conv2d(&xt, &w, None, 1, 1).unwrap();
    let r = reference(
        &xt.contiguous().unwrap(),
        &w,
        None,
        1,
        1,
        Activation::Identity,
    );
    assert!(rel_err(&y, &r) <= 1e-4);
}

#[test]
fn wide_patch_matrices_match() {
    // 40 input channels: patch matrices of 360 and 1,000 rows.
    check((2, 40, 24, 30, 6, 3, 1, 1), Activation::Elu, true, true);
    check(
        (3, 40, 26, 25, 5, 5, 2, 2),
        Activation::Identity,
        true,
        true,
    );
}

/// Largest |a - b| over max(1, max |b|).
fn slice_rel_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

#[test]
fn direct_and_gemm_paths_agree() {
    use crate::kernel::{conv2d_backward_with, conv2d_forward_with, ConvWeights, Needs, Path};
    use crate::ConvGeometry;
    if Path::best() != Path::Direct {
        eprintln!("no AVX-512 on this CPU: only the gemm path runs here");
        return;
    }
    let extra: &[Case] = &[
        (32, 3, 66, 200, 24, 5, 2, 0),
        (32, 24, 31, 98, 36, 5, 2, 0),
        (32, 48, 5, 22, 64, 3, 1, 0),
        (32, 3, 32, 64, 24, 5, 2, 2),
        (32, 64, 4, 8, 64, 3, 1, 1),
        (2, 5, 9, 9, 70, 3, 1, 1),
        (3, 70, 7, 8, 13, 3, 2, 2),
        (1, 3, 66, 200, 24, 5, 2, 0),
        (1, 4, 10, 11, 17, 5, 3, 2),
        // Small outputs: channels on the vector lanes (1, 2 + 2, 3 and 3 + 2 vectors).
        (3, 12, 4, 8, 16, 3, 1, 1),
        (3, 12, 4, 8, 64, 3, 1, 1),
        (3, 12, 4, 8, 40, 3, 1, 1),
        (3, 12, 4, 8, 80, 3, 1, 1),
        (2, 36, 7, 15, 48, 5, 2, 2),
        // Rows that are not whole tiles, over several blocks of patch rows.
        (3, 12, 3, 5, 64, 3, 1, 1),
        (3, 40, 3, 6, 48, 3, 1, 1),
    ];
    let mut lanes = 0;
    for &case in CASES.iter().chain(extra) {
        let (n, c, h, wd, o, k, s, p) = case;
        let g = ConvGeometry::new(&[n, c, h, wd], &[o, c, k, k], s, p).unwrap();
        lanes +=
            usize::from(n > 1 && crate::direct::lanes_pay(&crate::lowering::Lowering::new(&g)));
        let x = noise(n * c * h * wd, 3);
        let w: Vec<f32> = noise(o * g.ckk(), 4).iter().map(|v| v * 0.3).collect();
        let b = noise(o, 5);
        for act in [Activation::Elu, Activation::Identity] {
            let w = ConvWeights::new(&w, g.o, g.ckk());
            let yd = conv2d_forward_with(&g, &x, &w, Some(&b), act, Path::Direct);
            let yg = conv2d_forward_with(&g, &x, &w, Some(&b), act, Path::Gemm);
            assert!(slice_rel_err(&yd, &yg) <= 1e-5, "forward {case:?}");
            let gy = noise(yd.len(), 6);
            for input in [true, false] {
                let needs = Needs {
                    input,
                    weight: true,
                    bias: true,
                };
                let d = conv2d_backward_with(&g, &x, &w, &yd, &gy, act, needs, Path::Direct);
                let r = conv2d_backward_with(&g, &x, &w, &yg, &gy, act, needs, Path::Gemm);
                for (name, a, b) in [
                    ("weight", &d.weight, &r.weight),
                    ("bias", &d.bias, &r.bias),
                    ("input", &d.input, &r.input),
                ] {
                    match (a, b) {
                        (Some(a), Some(b)) => {
                            let e = slice_rel_err(a, b);
                            assert!(e <= 1e-5, "{name} {case:?} {act:?}: {e}");
                        }
                        (None, None) => {}
                        _ => panic!("{name} {case:?}: one path skipped it"),
                    }
                }
            }
        }
    }
    assert!(
        lanes >= 5,
        "only {lanes} cases took the channel-lane forward"
    );
}
