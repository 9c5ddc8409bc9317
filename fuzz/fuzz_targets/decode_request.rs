//! Proto bytes -> typed Score/Steer request -> the server's validation, against a tiny model's
//! config: must never panic, hang or allocate without bound, whatever the bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lps::config::{BundleConfig, Preset};
use lps::serve::{proto, validate};
use prost::Message;
use std::sync::OnceLock;

fn config() -> &'static BundleConfig {
    static CONFIG: OnceLock<BundleConfig> = OnceLock::new();
    CONFIG.get_or_init(|| BundleConfig::untrained(Preset::Tiny, Preset::Tiny.config(), vec!["agentview_image".into(), "robot0_eye_in_hand_image".into()], 7, 0))
}

const LIMITS: validate::Limits = validate::Limits { max_plans_per_request: 1024, allow_fault_injection: false };

fuzz_target!(|bytes: &[u8]| {
    if let Ok(request) = proto::SteerRequest::decode(bytes) {
        let _ = validate::job(request.observation.as_ref(), request.plans.as_ref(), false, config(), &LIMITS);
    }
    if let Ok(request) = proto::ScoreRequest::decode(bytes) {
        let _ = validate::job(request.observation.as_ref(), request.plans.as_ref(), request.return_step_values, config(), &LIMITS);
    }
});
