//! Layer transfer is real: the transferred model's conv layers are the guide's, bit for bit, its FC
//! layers are retrained, and the from-scratch baseline's conv layers are its own; checked on the model
//! files of the shared flow (`common::flow`, the real binary at 32x64), read by hand.

use crate::common::flow::flow;
use crate::common::safetensors::read_safetensors;

#[test]
fn transfer_keeps_the_guides_conv_tensors_bitwise() {
    let d = flow();
    let (guide, _) = read_safetensors(&d.join("models/guide_rgb.safetensors"));
    let (tr, _) = read_safetensors(&d.join("models/transferred_rgb.safetensors"));
    let (st, _) = read_safetensors(&d.join("models/standard_rgb.safetensors"));
    assert_eq!(
        guide.keys().collect::<Vec<_>>(),
        tr.keys().collect::<Vec<_>>()
    );
    assert_eq!(
        guide.keys().collect::<Vec<_>>(),
        st.keys().collect::<Vec<_>>()
    );
    let (mut conv, mut fc) = (0, 0);
    for (name, g) in &guide {
        let t = &tr[name];
        assert_eq!((&g.dtype, &g.shape), (&t.dtype, &t.shape), "{name}");
        if name.starts_with("conv") {
            assert!(
                g.bytes == t.bytes,
                "transferred {name} differs from the guide's (not frozen)"
            );
            assert!(
                g.bytes != st[name].bytes,
                "from-scratch {name} equals the guide's (not from scratch)"
            );
            conv += 1;
        } else if name.starts_with("fc") {
            assert!(
                g.bytes != t.bytes,
                "transferred {name} equals the guide's (not retrained)"
            );
            fc += 1;
        } else {
            panic!("unexpected tensor {name}");
        }
    }
    assert!(conv >= 2 && fc >= 2, "{conv} conv and {fc} fc tensors");
}
