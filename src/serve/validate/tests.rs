//! The edge's decoding under property tests (arbitrary bytes never panic; a request is accepted
//! exactly when it is consistent) and the refusal of an image that declares huge sides.

use super::*;
use crate::config::Preset;
use proptest::prelude::*;

fn config() -> BundleConfig {
    BundleConfig::untrained(
        Preset::Tiny,
        Preset::Tiny.config(),
        vec!["cam".into()],
        2,
        0,
    )
}

const LIMITS: Limits = Limits {
    max_plans_per_request: 32,
    allow_fault_injection: false,
    max_request_pixels: DEFAULT_MAX_REQUEST_PIXELS,
};

fn raw_request(
    shape: Vec<i64>,
    data_len: usize,
    height: u32,
    width: u32,
    pixels: usize,
) -> proto::SteerRequest {
    let image = proto::CameraImage {
        camera: "cam".into(),
        image: Some(proto::camera_image::Image::Raw(proto::RawImage {
            height,
            width,
            pixels: vec![7; pixels],
        })),
    };
    proto::SteerRequest {
        work_fraction: 0.0,
        compute_budget_ms: 0.0,
        observation: Some(proto::Observation {
            images: vec![image],
            history: Vec::new(),
            proprio: Vec::new(),
        }),
        plans: Some(proto::Tensor {
            shape,
            dtype: proto::DType::DtypeFloat32 as i32,
            data: vec![0; data_len],
        }),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Any bytes that decode as a request are validated without a panic.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        if let Ok(request) = <proto::SteerRequest as prost::Message>::decode(bytes.as_slice()) {
            let _ = job(request.observation.as_ref(), request.plans.as_ref(), false, Asks::default(), &config(), &LIMITS);
        }
    }

    /// A request is accepted exactly when its shapes and byte lengths agree with the model.
    #[test]
    fn requests_are_accepted_exactly_when_consistent(
        shape in proptest::collection::vec(prop_oneof![-2i64..70, Just(1i64 << 40), Just(i64::MAX)], 0..5),
        byte_delta in prop_oneof![Just(0i64), -9i64..9],
        side in prop_oneof![0u32..40, Just(4097u32), Just(u32::MAX)],
        pixel_delta in prop_oneof![Just(0i64), -4i64..4],
    ) {
        let config = config();
        let product = shape.iter().try_fold(1usize, |acc, &d| usize::try_from(d).ok().and_then(|d| acc.checked_mul(d)));
        let data_len = product.filter(|&p| p <= 1 << 16).map(|p| (p as i64 * 4 + byte_delta).max(0) as usize).unwrap_or(8);
        let pixels = if side <= 64 { ((side * side * 3) as i64 + pixel_delta).max(0) as usize } else { 12 };
        let request = raw_request(shape.clone(), data_len, side, side, pixels);
        let result = job(request.observation.as_ref(), request.plans.as_ref(), false, Asks::default(), &config, &LIMITS);
        let shape_ok = matches!(shape.as_slice(), [b, h, a] if (1..=32).contains(b) && *h >= 1 && *h as usize <= config.max_horizon && *a as usize == config.action_dim);
        let consistent = shape_ok && product.is_some_and(|p| data_len == p * 4) && (1..=64).contains(&side) && pixels == (side * side * 3) as usize;
        prop_assert_eq!(result.is_ok(), consistent, "shape {:?} bytes {} side {} pixels {}: {:?}", shape, data_len, side, pixels, result.as_ref().err());
        if let Err(status) = result {
            prop_assert_eq!(status.code(), tonic::Code::InvalidArgument);
            prop_assert!(status.message().starts_with("invalid "), "{}", status.message());
        }
    }
}

#[test]
fn an_encoded_image_declaring_huge_sides_is_refused_from_its_header() {
    let mut png = Vec::new();
    image::RgbImage::new(8, 8)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("encode");
    assert_eq!(
        decode_bounded(&png)
            .expect("a small PNG decodes")
            .dimensions(),
        (8, 8)
    );
    // Patch the IHDR width to 50000 (the decoder reads it before any CRC check matters).
    png[16..20].copy_from_slice(&50_000u32.to_be_bytes());
    let error = decode_bounded(&png).expect_err("refused");
    assert!(
        error.contains("50000") || error.contains("corrupt"),
        "{error}"
    );
    assert!(
        decode_bounded(b"not an image")
            .expect_err("refused")
            .contains("corrupt or unsupported")
    );
}
