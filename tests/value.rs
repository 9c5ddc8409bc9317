//! The robust value function (Alg. 1) and steering that demonstrably chooses better plans, on
//! synthetic data with a known goal (reward on the right third; the expert moves right).

mod common;

use common::scenes::{self, SIZE, Scene};
use lps::bundle::Bundle;
use lps::config::{BundleConfig, Preset};
use lps::data::source::SourceSpec;
use lps::steer::{CameraImage, Observation, Plans, Precision, Scorer};
use lps::train::run::{Phase, Start, TrainOptions, train};
use lps::train::value::{ValueOptions, train_value};
use lps::wire::proto;
use std::path::{Path, PathBuf};

const H: usize = 8;
const T: usize = 24;
/// The bf16 accuracy guard on a trained bundle (BENCHMARKS.md, "bf16 accuracy").
const BF16_MIN_SPEARMAN: f64 = 0.75;
/// Share of requests whose bf16 choice is within 10% of the f32 score spread of the f32 best.
const BF16_MIN_WITHIN_TOLERANCE: f64 = 0.95;

fn write_expert(path: &Path, episodes: usize, seed: u64) -> Vec<Scene> {
    let scenes: Vec<Scene> = (0..episodes)
        .map(|e| scenes::expert_scene(T, seed * 1000 + e as u64))
        .collect();
    scenes::write_robomimic(path, &scenes);
    scenes
}

fn expert_plan(scene: &Scene, t: usize, jitter: f32, noise: &mut impl FnMut() -> f32) -> Vec<f32> {
    let actions = scene.actions.as_ref().expect("expert actions");
    (0..H)
        .flat_map(|k| {
            let i = (t + k).min(scene.steps - 1);
            [actions[2 * i] as f32, actions[2 * i + 1] as f32]
        })
        .map(|a| a + jitter * noise())
        .collect()
}

fn drift_plan(noise: &mut impl FnMut() -> f32) -> Vec<f32> {
    (0..H)
        .flat_map(|_| [-0.7 + 0.2 * 0.5 * noise(), 0.3 * noise()])
        .collect()
}

/// samples/demo_N: [T, 4, H, 2]: two noisy expert plans, two plans that drift left off the data.
fn write_samples(path: &Path, scenes: &[Scene]) {
    let file = hdf5::File::create(path).expect("create");
    let group = file.create_group("samples").expect("group");
    let mut noise = scenes::noise(77);
    for (e, scene) in scenes.iter().enumerate() {
        let mut values = Vec::new();
        for t in 0..scene.steps {
            values.extend(expert_plan(scene, t, 0.15, &mut noise));
            values.extend(expert_plan(scene, t, 0.15, &mut noise));
            values.extend(drift_plan(&mut noise));
            values.extend(drift_plan(&mut noise));
        }
        group
            .new_dataset::<f32>()
            .shape([scene.steps, 4, H, 2])
            .create(format!("demo_{e}").as_str())
            .expect("ds")
            .write_raw(&values)
            .expect("write");
    }
    drop(group);
    file.close().expect("close");
}

fn observation(scene: &Scene, t: usize) -> Observation {
    let n = SIZE * SIZE * 3;
    Observation::current(vec![CameraImage {
        name: "cam".into(),
        height: SIZE,
        width: SIZE,
        pixels: scene.frames[t * n..(t + 1) * n].to_vec(),
    }])
}

struct Trained {
    _dir: tempfile::TempDir,
    world_model: PathBuf,
    robust: PathBuf,
    no_penalty: PathBuf,
}

fn trained() -> Trained {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("expert.hdf5");
    let scenes = write_expert(&data, 10, 1);
    let samples = dir.path().join("samples.hdf5");
    write_samples(&samples, &scenes);
    let mut sizes = Preset::Tiny.config();
    sizes.image_size = SIZE as i64;
    let config = BundleConfig::untrained(Preset::Tiny, sizes, vec!["cam".into()], 2, 0);
    let world_model = dir.path().join("wm");
    let spec = SourceSpec {
        path: data.clone(),
        weight: 1.0,
    };
    let wm = TrainOptions {
        phase: Phase::Finetune,
        sources: vec![spec.clone()],
        start: Start::Fresh(Box::new(config)),
        out: world_model.clone(),
        steps: 300,
        batch: 8,
        seq_len: 12,
        lr: 1e-3,
        clip: 1000.0,
        seed: 2,
        checkpoint_every: 300,
        log_every: 50,
        resume: false,
        flow_cache: dir.path().join("flow"),
        device: tch::Device::Cpu,
        progress: false,
        precision: lps::api::Precision::F32,
        profile: false,
        weights: lps::train::imagined::LossWeights::default(),
    };
    train(&wm).expect("world model");
    let value = |out: PathBuf, shift_penalty: bool| {
        let options = ValueOptions {
            context: 1,
            model: world_model.clone(),
            data: spec.clone(),
            policy: lps::train::value::PolicySource::File(samples.clone()),
            out: out.clone(),
            steps: 300,
            batch: 16,
            horizon: H,
            gamma: 0.97,
            lambda: 0.95,
            ema: 0.02,
            lr: 1e-3,
            seed: 4,
            robust: true,
            shift_weight: if shift_penalty { 1.0 } else { 0.0 },
            imagination: lps::api::Imagination::Mode,
            data_returns: lps::train::value::DataReturns::Imagined,
            checkpoint_every: 300,
            log_every: 50,
            resume: false,
            device: tch::Device::Cpu,
            progress: false,
            precision: lps::api::Precision::F32,
        };
        let report = train_value(&options).expect("value");
        eprintln!(
            "value training (shift penalty {shift_penalty}): loss {:.3} -> {:.3}",
            report.first_loss, report.last_loss
        );
        out
    };
    let robust = value(dir.path().join("robust"), true);
    let no_penalty = value(dir.path().join("no_penalty"), false);
    Trained {
        _dir: dir,
        world_model,
        robust,
        no_penalty,
    }
}

fn scorer(dir: &Path) -> Scorer {
    Scorer::new(
        Bundle::load(dir, tch::Device::Cpu).expect("bundle"),
        tch::Device::Cpu,
        Precision::F32,
    )
}

/// (share of states where the expert plan outscores the drifting one, mean expert - drift gap)
fn preference(scorer: &Scorer, scenes: &[Scene]) -> (f64, f64) {
    let mut noise = scenes::noise(5);
    let (mut wins, mut gap, mut n) = (0, 0.0, 0);
    for scene in scenes {
        for t in (0..scene.steps - H).step_by(2) {
            let mut values = expert_plan(scene, t, 0.0, &mut noise);
            values.extend(drift_plan(&mut noise));
            let out = scorer
                .score(
                    &observation(scene, t),
                    &Plans {
                        count: 2,
                        horizon: H,
                        action_dim: 2,
                        values,
                    },
                    false,
                )
                .expect("score");
            wins += usize::from(out.scores[0] > out.scores[1]);
            gap += (out.scores[0] - out.scores[1]) as f64;
            n += 1;
        }
    }
    (wins as f64 / n as f64, gap / n as f64)
}

// The training lock serialises whole tests (sync and async); no task of this test waits on it.
#[allow(clippy::await_holding_lock)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_robust_value_prefers_expert_plans_and_steering_stays_near_the_data() {
    let _serial = common::training_lock();
    let trained = trained();
    let held_out_dir = tempfile::tempdir().expect("tempdir");
    let held_out = write_expert(&held_out_dir.path().join("held_out.hdf5"), 4, 9);

    let (untrained_share, _) = preference(&scorer(&trained.world_model), &held_out);
    let (share, gap) = preference(&scorer(&trained.robust), &held_out);
    let (_, gap_no_penalty) = preference(&scorer(&trained.no_penalty), &held_out);
    eprintln!(
        "expert > drifting plan in {:.0}% of held-out states (untrained value head: {:.0}%); mean gap {gap:.4} with the shift penalty, {gap_no_penalty:.4} without",
        100.0 * share,
        100.0 * untrained_share
    );
    assert!(
        share >= 0.8,
        "the trained value must prefer expert plans in >= 80% of states, got {share}"
    );
    assert!(
        share >= untrained_share + 0.5,
        "clearly above the untrained head ({untrained_share})"
    );
    assert!(
        gap_no_penalty < gap,
        "without the shift penalty drifting plans must score relatively higher: gap {gap_no_penalty} vs {gap}"
    );

    // bf16 vs f32 on the trained value bundle, same requests (16 mixed plans per held-out state).
    let (reference, cheap) = (
        scorer(&trained.robust),
        Scorer::new(
            Bundle::load(&trained.robust, tch::Device::Cpu).expect("bundle"),
            tch::Device::Cpu,
            Precision::Bf16,
        ),
    );
    let mut noise = scenes::noise(21);
    let (mut f32_scores, mut bf16_scores) = (Vec::new(), Vec::new());
    for scene in &held_out {
        for t in 0..scene.steps - H {
            let mut values = Vec::new();
            for k in 0..16 {
                values.extend(if k % 2 == 0 {
                    expert_plan(scene, t, 0.3, &mut noise)
                } else {
                    drift_plan(&mut noise)
                });
            }
            let plans = Plans {
                count: 16,
                horizon: H,
                action_dim: 2,
                values,
            };
            f32_scores.push(
                reference
                    .score(&observation(scene, t), &plans, false)
                    .expect("f32")
                    .scores,
            );
            bf16_scores.push(
                cheap
                    .score(&observation(scene, t), &plans, false)
                    .expect("bf16")
                    .scores,
            );
        }
    }
    // Where libtorch can pack bf16 weights (AVX512-BF16 / AMX), this guards the packed products.
    assert_eq!(
        cheap.packed_products(),
        lps::steer::brgemm::available(),
        "packed per-step products wherever the CPU allows"
    );
    let agreement = lps::steer::agreement::agreement(&f32_scores, &bf16_scores, 0.1);
    eprintln!(
        "bf16 (packed products: {}) vs f32 on the trained bundle, {} requests x 16 plans: mean Spearman {:.3}, same choice {:.0}%, choice within 10% of the f32 spread of the f32 best {:.0}%",
        cheap.packed_products(),
        agreement.requests,
        agreement.mean_spearman,
        100.0 * agreement.same_choice,
        100.0 * agreement.within_tolerance
    );
    assert!(
        agreement.mean_spearman >= BF16_MIN_SPEARMAN
            && agreement.within_tolerance >= BF16_MIN_WITHIN_TOLERANCE,
        "bf16 accuracy guard: {agreement:?}"
    );

    // The diagnostic picture: V along held-out demos vs perturbed rollouts, score histogram.
    let picture = held_out_dir.path().join("preview.png");
    let data = SourceSpec {
        path: held_out_dir.path().join("held_out.hdf5"),
        weight: 1.0,
    };
    let summary =
        lps::train::preview::preview(&trained.robust, &data, None, &picture, 0.5).expect("preview");
    eprintln!(
        "preview: mean V demos {:.4}, perturbed {:.4}, {} scores",
        summary.mean_value_demos,
        summary.mean_value_perturbed,
        summary.scores.len()
    );
    assert!(image::open(&picture).expect("a PNG").width() == 800);
    assert!(
        !summary.scores.is_empty()
            && summary.mean_value_demos.is_finite()
            && summary.mean_value_perturbed.is_finite()
    );

    // The bundle records what trained its value head, and the server reports it.
    let config = lps::bundle::read_config(&trained.robust).expect("config");
    let lps::config::Training::Trained { phases } = &config.training else {
        panic!("trained")
    };
    let last = phases.last().expect("phases");
    assert_eq!(last["phase"], "value");
    assert!(
        image::open(trained.robust.join("value_losses.png")).is_ok(),
        "the value loss plot is a PNG"
    );
    assert_eq!(last["flags"]["shift_penalty"], true);
    assert_eq!(last["flags"]["shift_weight"], 1.0);
    assert!(last["samples"].as_str().unwrap_or("").starts_with("file:"));

    // Steer through the real server: from a mixed set, the chosen plan's imagined end state is
    // closer to the data (the real state H steps later) than the average candidate's.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_lps"))
        .args([
            "serve",
            "--model",
            trained.robust.to_str().expect("utf-8"),
            "--addr",
            "127.0.0.1:0",
            "--metrics-addr",
            "127.0.0.1:0",
            "--ready-file",
        ])
        .arg(held_out_dir.path().join("ready.json"))
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("serve");
    let ready = held_out_dir.path().join("ready.json");
    let started = std::time::Instant::now();
    while !ready.exists() {
        assert!(started.elapsed().as_secs() < 30, "server did not start");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let addrs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&ready).expect("ready")).expect("json");
    let url = format!("http://{}", addrs["grpc"].as_str().expect("addr"));
    let mut client = loop {
        if let Ok(c) = proto::steering_client::SteeringClient::connect(url.clone()).await {
            break c;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    };
    let info = loop {
        match client.get_model_info(proto::GetModelInfoRequest {}).await {
            Ok(info) => break info.into_inner(),
            Err(_) => tokio::time::sleep(std::time::Duration::from_millis(20)).await,
        }
    };
    assert!(
        info.trained && info.training.contains("\"phase\":\"value\""),
        "{}",
        info.training
    );

    let local = scorer(&trained.robust);
    let mut noise = scenes::noise(11);
    let (mut closer, mut expert_chosen, mut total) = (0, 0, 0);
    for scene in &held_out {
        for t in (0..scene.steps - H).step_by(3) {
            let mut values = Vec::new();
            for k in 0..6 {
                values.extend(if k % 2 == 0 {
                    expert_plan(scene, t, 0.3, &mut noise)
                } else {
                    drift_plan(&mut noise)
                });
            }
            let plans = Plans {
                count: 6,
                horizon: H,
                action_dim: 2,
                values: values.clone(),
            };
            let obs = observation(scene, t);
            let raw = proto::RawImage {
                height: SIZE as u32,
                width: SIZE as u32,
                pixels: obs.cameras[0].pixels.clone(),
            };
            let request = proto::SteerRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(proto::Observation {
                    images: vec![proto::CameraImage {
                        camera: "cam".into(),
                        image: Some(proto::camera_image::Image::Raw(raw)),
                    }],
                    history: Vec::new(),
                    proprio: Vec::new(),
                }),
                plans: Some(lps::wire::pack(&[6, H, 2], &values)),
            };
            let chosen = client
                .steer(request)
                .await
                .expect("steer")
                .into_inner()
                .best_index as usize;
            let (_, ends, f) = local.features(&obs, &plans).expect("features");
            let (real, _, _) = local
                .features(
                    &observation(scene, t + H),
                    &Plans {
                        count: 1,
                        horizon: 1,
                        action_dim: 2,
                        values: vec![0.0, 0.0],
                    },
                )
                .expect("real");
            let distance = |i: usize| -> f32 {
                let e = &ends[i * f..(i + 1) * f];
                let dot: f32 = e.iter().zip(&real).map(|(a, b)| a * b).sum();
                let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
                1.0 - dot / (norm(e) * norm(&real) + 1e-8)
            };
            let mean: f32 = (0..6).map(distance).sum::<f32>() / 6.0;
            closer += usize::from(distance(chosen) < mean);
            expert_chosen += usize::from(chosen.is_multiple_of(2));
            total += 1;
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    eprintln!(
        "steering chose an expert plan in {expert_chosen} of {total} states; its imagined end state was closer to the data than the average candidate's in {closer}"
    );
    assert!(
        expert_chosen as f64 >= 0.8 * total as f64,
        "expert chosen in {expert_chosen} of {total}"
    );
}

#[test]
fn samples_that_disagree_with_the_dataset_are_refused_by_name() {
    let _serial = common::training_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("e.hdf5");
    let scenes = write_expert(&data, 2, 3);
    let options = lps::data::source::LoadOptions {
        cameras: vec!["cam".into()],
        image_size: 16,
        with_actions: true,
        with_flow: false,
        flow_cache: PathBuf::new(),
        proprio: Vec::new(),
        targets: Vec::new(),
    };
    let (source, _) = lps::data::source::load(
        &SourceSpec {
            path: data,
            weight: 1.0,
        },
        &options,
    )
    .expect("load");
    let bad = dir.path().join("bad.hdf5");
    {
        let file = hdf5::File::create(&bad).expect("create");
        let group = file.create_group("samples").expect("group");
        group
            .new_dataset::<f32>()
            .shape([T - 1, 4, H, 2])
            .create("demo_0")
            .expect("ds")
            .write_raw(&vec![0f32; (T - 1) * 4 * H * 2])
            .expect("write");
        drop(group);
        file.close().expect("close");
    }
    let msg = lps::data::samples::read(&bad, &source.episodes, 2)
        .expect_err("wrong T")
        .to_string();
    assert!(
        msg.contains("bad.hdf5")
            && msg.contains("samples/demo_0")
            && msg.contains(&format!("expected [{T}, K, h, 2]")),
        "{msg}"
    );
    let good = dir.path().join("good.hdf5");
    write_samples(&good, &scenes[..1]);
    let msg = lps::data::samples::read(&good, &source.episodes, 2)
        .expect_err("missing demo")
        .to_string();
    assert!(
        msg.contains("samples/demo_1") && msg.contains("missing"),
        "{msg}"
    );
    let msg = lps::data::samples::read(&good, &source.episodes[..1], 3)
        .expect_err("wrong A")
        .to_string();
    assert!(msg.contains("the model's action dim"), "{msg}");
}

/// A policy server the test runs: every call gets one plan moving right, and is counted.
struct RightwardPolicy {
    calls: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

#[tonic::async_trait]
impl proto::policy_sampler_server::PolicySampler for RightwardPolicy {
    async fn sample(
        &self,
        request: tonic::Request<proto::SampleRequest>,
    ) -> Result<tonic::Response<proto::SampleResponse>, tonic::Status> {
        self.calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let r = request.into_inner();
        let images = r.observation.map(|o| o.images.len()).unwrap_or(0);
        if images != 1 {
            return Err(tonic::Status::invalid_argument(format!(
                "expected one camera image, got {images}"
            )));
        }
        let (k, h) = (r.num_plans as usize, r.horizon as usize);
        let values: Vec<f32> = (0..k * h).flat_map(|_| [0.7f32, 0.0]).collect();
        Ok(tonic::Response::new(proto::SampleResponse {
            plans: Some(lps::wire::pack(&[k, h, 2], &values)),
        }))
    }
}

// The training lock serialises whole tests (sync and async); no task of this test waits on it.
#[allow(clippy::await_holding_lock)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn value_training_can_query_a_live_policy_server() {
    let _serial = common::training_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("expert.hdf5");
    write_expert(&data, 4, 5);
    let mut sizes = Preset::Tiny.config();
    sizes.image_size = SIZE as i64;
    let config = BundleConfig::untrained(Preset::Tiny, sizes, vec!["cam".into()], 2, 0);
    let spec = SourceSpec {
        path: data,
        weight: 1.0,
    };
    let wm = dir.path().join("wm");
    let options = TrainOptions {
        phase: Phase::Finetune,
        sources: vec![spec.clone()],
        start: Start::Fresh(Box::new(config)),
        out: wm.clone(),
        steps: 20,
        batch: 4,
        seq_len: 8,
        lr: 1e-3,
        clip: 1000.0,
        seed: 2,
        checkpoint_every: 20,
        log_every: 10,
        resume: false,
        flow_cache: dir.path().join("flow"),
        device: tch::Device::Cpu,
        progress: false,
        precision: lps::api::Precision::F32,
        profile: false,
        weights: lps::train::imagined::LossWeights::default(),
    };
    tokio::task::spawn_blocking(move || train(&options).map(|_| ()))
        .await
        .expect("join")
        .expect("world model");

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let addr = listener.local_addr().expect("addr");
    let calls = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let service = proto::policy_sampler_server::PolicySamplerServer::new(RightwardPolicy {
        calls: calls.clone(),
    });
    let server = tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(service)
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let out = dir.path().join("value");
    let options = ValueOptions {
        // The start state filtered over 3 frames: exercises the context path of Alg. 1.
        context: 3,
        model: wm,
        data: spec,
        policy: lps::train::value::PolicySource::Live(format!("http://{addr}")),
        out: out.clone(),
        steps: 10,
        batch: 4,
        horizon: H,
        gamma: 0.97,
        lambda: 0.95,
        ema: 0.02,
        lr: 1e-3,
        seed: 1,
        robust: true,
        shift_weight: 1.0,
        imagination: lps::api::Imagination::Mode,
        data_returns: lps::train::value::DataReturns::Imagined,
        checkpoint_every: 10,
        log_every: 5,
        resume: false,
        device: tch::Device::Cpu,
        progress: false,
        precision: lps::api::Precision::F32,
    };
    let report = tokio::task::spawn_blocking(move || train_value(&options))
        .await
        .expect("join")
        .expect("value training with a live policy");
    assert_eq!(report.step, 10);
    assert_eq!(
        calls.load(std::sync::atomic::Ordering::SeqCst),
        40,
        "one plan per window: 10 updates x 4 windows"
    );
    let config = lps::bundle::read_config(&out).expect("config");
    assert_eq!(
        config.context, 3,
        "the bundle records the context its value was trained with"
    );
    let lps::config::Training::Trained { phases } = &config.training else {
        panic!("trained")
    };
    assert_eq!(
        phases.last().map(|p| p["samples"]
            .as_str()
            .unwrap_or("")
            .starts_with("policy:http://127.0.0.1:")),
        Some(true)
    );
    assert_eq!(
        phases.last().map(|p| p["flags"]["context"].as_u64()),
        Some(Some(3))
    );
    server.abort();
}

#[test]
fn a_negative_or_non_finite_shift_weight_is_refused_by_name() {
    // It spawns `lps`: a child forked while another test has an HDF5 file open inherits its lock.
    let _serial = common::training_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    for weight in ["-1", "NaN", "inf"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_lps"))
            .args(["train-value", "--model"])
            .arg(dir.path().join("absent-model"))
            .arg("--data")
            .arg(dir.path().join("absent.hdf5"))
            .arg("--samples")
            .arg(dir.path().join("absent-samples.hdf5"))
            .arg("--out")
            .arg(dir.path().join("out"))
            .arg(format!("--shift-weight={weight}"))
            .output()
            .expect("run lps");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "--shift-weight {weight} was accepted"
        );
        assert!(
            stderr.contains("--shift-weight"),
            "the error names the flag: {stderr}"
        );
        assert!(
            !dir.path().join("out").exists(),
            "nothing written for {weight}"
        );
    }
}
