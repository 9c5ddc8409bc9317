//! The wire contract `lps.v1` (proto/lps/v1/lps.proto): the generated protobuf types and tonic
//! stubs, and the packing a client does (raw images, float32 tensors, the model's action
//! normalization). The server (`serve`), the clients (`client`) and training's live policy
//! all speak it; none of them imports another for it.

use crate::api::CameraImage;

/// Generated protobuf types and tonic stubs of `lps.v1`.
pub mod proto {
    #![allow(missing_docs, clippy::all)]
    tonic::include_proto!("lps.v1");
    /// Encoded descriptors of `lps.v1`, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("lps_descriptor");
}

/// A camera image as the raw `HxWx3` message a client sends (the reverse of decoding one).
pub fn raw_image(image: CameraImage) -> proto::CameraImage {
    proto::CameraImage {
        camera: image.name,
        image: Some(proto::camera_image::Image::Raw(proto::RawImage {
            height: image.height as u32,
            width: image.width as u32,
            pixels: image.pixels,
        })),
    }
}

/// Packs `values` as a float32 tensor message of `shape`.
pub fn pack(shape: &[usize], values: &[f32]) -> proto::Tensor {
    proto::Tensor {
        shape: shape.iter().map(|&d| d as i64).collect(),
        dtype: proto::DType::DtypeFloat32 as i32,
        data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

/// `info`'s action normalization `(shift, scale)` (normalized = (raw - shift) / scale), or the
/// identity when the server reports none.
pub fn normalization(info: &proto::ModelInfo) -> (Vec<f32>, Vec<f32>) {
    let a = info.action_dim as usize;
    info.normalization
        .as_ref()
        .map(|n| (n.shift.clone(), n.scale.clone()))
        .unwrap_or_else(|| (vec![0.0; a], vec![1.0; a]))
}
