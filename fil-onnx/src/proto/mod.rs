//! ONNX's own protobuf messages (`onnx.proto` of the ONNX release named in `onnx.rs`'s first
//! line), as prost types generated once by `scripts/gen_onnx_proto.sh` and checked in: the build
//! needs no protoc.

#[allow(
    clippy::all,
    clippy::pedantic,
    missing_docs,
    rustdoc::all,
    unreachable_pub
)]
pub mod onnx {
    include!("onnx.rs");
}
