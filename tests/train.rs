//! World-model training on synthetic robomimic data with known dynamics (`tiny` preset).

mod common;

use common::scenes::{self, SIZE};
use lps::config::{BundleConfig, Preset};
use lps::data::source::SourceSpec;
use lps::train::run::{Phase, Start, TrainOptions, TrainReport, train};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn tiny_config() -> BundleConfig {
    let mut sizes = Preset::Tiny.config();
    sizes.image_size = SIZE as i64;
    BundleConfig::untrained(Preset::Tiny, sizes, vec!["cam".into()], 2, 0)
}

fn options(
    phase: Phase,
    sources: Vec<SourceSpec>,
    start: Start,
    out: &Path,
    steps: u64,
    cache: &Path,
) -> TrainOptions {
    TrainOptions {
        phase,
        sources,
        start,
        out: out.to_path_buf(),
        steps,
        batch: 8,
        seq_len: 12,
        lr: 1e-3,
        clip: 1000.0,
        seed: 3,
        checkpoint_every: 100,
        log_every: 20,
        resume: false,
        flow_cache: cache.to_path_buf(),
        device: tch::Device::Cpu,
        progress: false,
        precision: lps::api::Precision::F32,
        profile: false,
        weights: lps::train::imagined::LossWeights::default(),
    }
}

fn spec(path: &Path) -> SourceSpec {
    SourceSpec {
        path: path.to_path_buf(),
        weight: 1.0,
    }
}

struct Data {
    dir: tempfile::TempDir,
    pretrain: Vec<PathBuf>,
    target: PathBuf,
}

fn data() -> Data {
    let dir = tempfile::tempdir().expect("tempdir");
    let pretrain = scenes::write_pretraining(dir.path(), 6, 30);
    let target = dir.path().join("target.hdf5");
    scenes::write_target(&target, 8, 30, 1);
    Data {
        dir,
        pretrain,
        target,
    }
}

fn pretrain(data: &Data, steps: u64) -> TrainReport {
    tch::set_num_threads(1);
    let out = data.dir.path().join("pretrained");
    let sources = data.pretrain.iter().map(|p| spec(p)).collect();
    train(&options(
        Phase::Pretrain,
        sources,
        Start::Fresh(Box::new(tiny_config())),
        &out,
        steps,
        &data.dir.path().join("flow"),
    ))
    .expect("pretrain")
}

#[test]
fn pretraining_on_flow_then_finetuning_on_actions_learns_the_dynamics() {
    let _serial = common::training_lock();
    let data = data();
    let started = Instant::now();
    let report = pretrain(&data, 300);
    let (first, last) = (report.first_losses["loss"], report.last_losses["loss"]);
    eprintln!(
        "pretraining: loss {first:.1} -> {last:.1} in 300 steps ({:.1} s)",
        started.elapsed().as_secs_f64()
    );
    assert!(
        last < first / 3.0,
        "pretraining loss must fall by 3x: {first} -> {last}"
    );
    assert!(
        data.dir
            .path()
            .join("pretrained/openloop-00000300.png")
            .exists()
    );
    assert!(
        image::open(data.dir.path().join("pretrained/losses.png")).is_ok(),
        "the loss plot is a PNG"
    );
    assert!(data.dir.path().join("pretrained/config.json").exists());

    let cache = data.dir.path().join("flow");
    let pretrained = data.dir.path().join("pretrained");
    let finetuned = data.dir.path().join("finetuned");
    let scratch = data.dir.path().join("scratch");
    let from = train(&options(
        Phase::Finetune,
        vec![spec(&data.target)],
        Start::From {
            dir: pretrained.clone(),
            targets: None,
        },
        &finetuned,
        300,
        &cache,
    ))
    .expect("finetune");
    let alone = train(&options(
        Phase::Finetune,
        vec![spec(&data.target)],
        Start::Fresh(Box::new(tiny_config())),
        &scratch,
        300,
        &cache,
    ))
    .expect("from scratch");
    let (pre, sc) = (
        from.open_loop.expect("open loop"),
        alone.open_loop.expect("open loop"),
    );
    eprintln!(
        "finetuning 300 steps: open-loop MSE from the pretrained bundle {:.5}, from scratch {:.5}, copy-last-frame baseline {:.5}; final loss {:.2} vs {:.2}",
        pre.model_mse,
        sc.model_mse,
        pre.copy_last_mse,
        from.last_losses["loss"],
        alone.last_losses["loss"]
    );
    assert!(
        pre.model_mse < pre.copy_last_mse,
        "the finetuned model must beat copying the last frame: {pre:?}"
    );
    assert!(pre.model_mse.is_finite() && sc.model_mse.is_finite());

    // The finetuned bundle records both phases and its action statistics, and is servable.
    let config = lps::bundle::read_config(&finetuned).expect("bundle");
    let lps::config::Training::Trained { phases } = &config.training else {
        panic!("trained")
    };
    assert_eq!(phases.len(), 2);
    assert_eq!(phases[0]["phase"], "pretrain");
    assert_eq!(phases[1]["phase"], "finetune");
    assert_eq!(config.normalization.method, "minmax");
    assert!(
        config
            .normalization
            .scale
            .iter()
            .all(|s| (*s - 1.0).abs() < 0.01),
        "actions span [-1, 1]: {:?}",
        config.normalization
    );
    lps::bundle::Bundle::load(&finetuned, tch::Device::Cpu).expect("the finetuned bundle loads");
}

fn lps_train(args: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_lps"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn lps")
}

/// Runs `lps ARGS` to the end; its output, stderr included.
fn lps_output(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lps"))
        .args(args)
        .output()
        .expect("run lps")
}

/// `lps finetune` of a fresh tiny model reading the blob data's 16 px `cam` with 2-d actions:
/// the words every finetuning test here starts with.
fn tiny_finetune<'a>() -> Vec<&'a str> {
    vec![
        "finetune",
        "--from-scratch",
        "--preset",
        "tiny",
        "--camera",
        "cam",
        "--image-size",
        "16",
        "--action-dim",
        "2",
    ]
}

/// The words of a tiny-model finetuning run: EXTRA (the command, its start and what it reads),
/// then DATA, OUT, STEPS, a BATCH x 8 window at lr 1e-3, a log line every LOG_EVERY steps and
/// the flow cache CACHE.
fn finetune_words<'a>(
    extra: &[&'a str],
    data: &'a str,
    out: &'a str,
    steps: &'a str,
    batch: &'a str,
    log_every: &'a str,
    cache: &'a str,
) -> Vec<&'a str> {
    let mut args = extra.to_vec();
    args.extend([
        "--data",
        data,
        "--out",
        out,
        "--steps",
        steps,
        "--batch",
        batch,
        "--seq-len",
        "8",
        "--lr",
        "1e-3",
        "--log-every",
        log_every,
        "--flow-cache",
        cache,
    ]);
    args
}

/// The resume tests' run: 60 steps of batch 4, a checkpoint and a log line every 5.
fn finetune_args<'a>(data: &'a str, out: &'a str, cache: &'a str, resume: bool) -> Vec<&'a str> {
    let mut args = finetune_words(&tiny_finetune(), data, out, "60", "4", "5", cache);
    args.extend(["--checkpoint-every", "5"]);
    if resume {
        args.push("--resume");
    }
    args
}

fn read_tensors(dir: &Path, prefix: &str) -> std::collections::BTreeMap<String, tch::Tensor> {
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("checkpoint/state.json")).expect("state"),
    )
    .expect("json");
    let step = state["step"].as_u64().expect("step");
    lps::bundle::read_tensors(&dir.join(format!("checkpoint/{prefix}-{step:08}.safetensors")))
        .expect("tensors")
}

#[test]
fn a_killed_run_resumes_to_the_same_step_weights_and_optimizer_state() {
    let _serial = common::training_lock();
    let data = data();
    let target = data.target.to_str().expect("utf-8");
    let cache = data.dir.path().join("flow");
    let cache = cache.to_str().expect("utf-8");
    let straight = data.dir.path().join("straight");
    let killed = data.dir.path().join("killed");
    let status = lps_train(&finetune_args(
        target,
        straight.to_str().expect("utf-8"),
        cache,
        false,
    ))
    .wait()
    .expect("wait");
    assert!(status.success());

    // Kill -9 once a checkpoint past step 10 exists, then resume.
    let mut child = lps_train(&finetune_args(
        target,
        killed.to_str().expect("utf-8"),
        cache,
        false,
    ));
    let started = Instant::now();
    loop {
        let step = std::fs::read_to_string(killed.join("checkpoint/state.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["step"].as_u64());
        if step.is_some_and(|s| s >= 10) {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().expect("kill -9");
    let _ = child.wait();
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(killed.join("checkpoint/state.json")).expect("state"),
    )
    .expect("json");
    let killed_at = state["step"].as_u64().expect("step");
    assert!(
        killed_at < 60,
        "the run was killed before the end (at checkpoint {killed_at})"
    );
    let status = lps_train(&finetune_args(
        target,
        killed.to_str().expect("utf-8"),
        cache,
        true,
    ))
    .wait()
    .expect("wait");
    assert!(status.success());

    for prefix in ["model", "optimizer"] {
        let (a, b) = (
            read_tensors(&straight, prefix),
            read_tensors(&killed, prefix),
        );
        assert_eq!(
            a.keys().collect::<Vec<_>>(),
            b.keys().collect::<Vec<_>>(),
            "{prefix} tensors"
        );
        for (name, x) in &a {
            let diff = (x - &b[name]).abs().max().double_value(&[]);
            assert!(
                diff <= 1e-6,
                "{prefix} {name} differs by {diff} after resuming from step {killed_at}"
            );
        }
    }
    let steps = |dir: &Path| {
        std::fs::read_to_string(dir.join("losses.jsonl"))
            .expect("log")
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .map(|v| v["step"].as_u64().unwrap_or(0))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        steps(&straight),
        steps(&killed),
        "the resumed log has each step once"
    );
    assert_eq!(steps(&killed).last(), Some(&60));
}

#[test]
fn kill_9_during_checkpoint_writes_never_loses_the_last_good_checkpoint() {
    let _serial = common::training_lock();
    let data = data();
    let target = data.target.to_str().expect("utf-8");
    let cache = data.dir.path().join("flow");
    let cache = cache.to_str().expect("utf-8");
    let out = data.dir.path().join("drill");
    let out_str = out.to_str().expect("utf-8");
    // A checkpoint every step: most moments of the run are inside or near a checkpoint write.
    let args = |resume: bool| {
        let mut args = finetune_args(target, out_str, cache, resume);
        let at = args
            .iter()
            .position(|a| *a == "--checkpoint-every")
            .expect("flag")
            + 1;
        args[at] = "1";
        args
    };
    let state_step = || {
        std::fs::read_to_string(out.join("checkpoint/state.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["step"].as_u64())
    };
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let (mut last, mut kills) = (0u64, Vec::new());
    for round in 0..6 {
        let mut child = lps_train(&args(round > 0));
        let started = Instant::now();
        while state_step().is_none_or(|s| s <= last) {
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "no new checkpoint in round {round}"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        std::thread::sleep(Duration::from_micros(seed % 20_000));
        child.kill().expect("kill -9");
        let _ = child.wait();
        // What state.json names is complete: both tensor files read in full.
        let step = state_step().expect("state.json survives");
        assert!(
            step >= last,
            "the checkpoint never goes back: {step} after {last}"
        );
        assert!(
            !read_tensors(&out, "model").is_empty() && !read_tensors(&out, "optimizer").is_empty(),
            "checkpoint {step} reads in full after kill -9"
        );
        kills.push(step);
        last = step;
        if step >= 55 {
            break;
        }
    }
    let status = lps_train(&args(true)).wait().expect("wait");
    assert!(
        status.success(),
        "the run resumes after {} kills",
        kills.len()
    );
    eprintln!(
        "kill -9 drill: killed at checkpoints {kills:?}; each time the last checkpoint read in full and the run resumed to the end"
    );
    lps::bundle::Bundle::load(&out, tch::Device::Cpu).expect("the final bundle loads");
}

fn load_error(path: &Path, with_actions: bool) -> String {
    let options = lps::data::source::LoadOptions {
        cameras: vec!["cam".into()],
        image_size: 16,
        with_actions,
        with_flow: !with_actions,
        flow_cache: path.with_extension("flowcache"),
        proprio: Vec::new(),
        targets: Vec::new(),
    };
    match lps::data::source::load(&spec(path), &options) {
        Ok(_) => panic!("{} should be refused", path.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn each_kind_of_bad_data_is_named() {
    let _serial = common::training_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let write = |name: &str, build: &dyn Fn(&hdf5::Group)| {
        let path = dir.path().join(name);
        let file = hdf5::File::create(&path).expect("create");
        let demo = file
            .create_group("data")
            .and_then(|d| d.create_group("demo_0"))
            .expect("demo");
        build(&demo);
        path
    };
    let frames = vec![0u8; 4 * 16 * 16 * 3];
    let good_frames = |g: &hdf5::Group| {
        g.new_dataset::<u8>()
            .shape([4, 16, 16, 3])
            .create("obs/cam")
            .expect("cam")
            .write_raw(&frames)
            .expect("write");
    };

    let no_actions = write("no_actions.hdf5", &|g| good_frames(g));
    let msg = load_error(&no_actions, true);
    assert!(
        msg.contains("no_actions.hdf5")
            && msg.contains("data/demo_0/actions")
            && msg.contains("missing key"),
        "{msg}"
    );

    let float_frames = write("float_frames.hdf5", &|g| {
        g.new_dataset::<f32>()
            .shape([4, 16, 16, 3])
            .create("obs/cam")
            .expect("cam")
            .write_raw(&vec![0f32; 4 * 16 * 16 * 3])
            .expect("write");
    });
    let msg = load_error(&float_frames, false);
    assert!(
        msg.contains("data/demo_0/obs/cam") && msg.contains("expected uint8 frames"),
        "{msg}"
    );

    let flat_frames = write("flat_frames.hdf5", &|g| {
        g.new_dataset::<u8>()
            .shape([4, 16, 48])
            .create("obs/cam")
            .expect("cam")
            .write_raw(&frames)
            .expect("write");
    });
    let msg = load_error(&flat_frames, false);
    assert!(
        msg.contains("expected [T, H, W, 3] uint8 frames, got shape [4, 16, 48]"),
        "{msg}"
    );

    let empty = write("empty.hdf5", &|g| {
        g.new_dataset::<u8>()
            .shape([0, 16, 16, 3])
            .create("obs/cam")
            .expect("cam");
    });
    let msg = load_error(&empty, false);
    assert!(
        msg.contains("empty.hdf5") && msg.contains("empty episode"),
        "{msg}"
    );

    let short_actions = write("short_actions.hdf5", &|g| {
        good_frames(g);
        g.new_dataset::<f64>()
            .shape([3, 2])
            .create("actions")
            .expect("actions")
            .write_raw(&[0f64; 6])
            .expect("write");
    });
    let msg = load_error(&short_actions, true);
    assert!(
        msg.contains("data/demo_0/actions")
            && msg.contains("expected [4, A] float actions, got shape [3, 2]"),
        "{msg}"
    );

    let target = dir.path().join("target.hdf5");
    scenes::write_target(&target, 2, 10, 4);
    let truncated = dir.path().join("truncated.hdf5");
    let bytes = std::fs::read(&target).expect("read");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("truncate");
    let msg = load_error(&truncated, true);
    assert!(
        msg.contains("truncated.hdf5")
            && (msg.contains("truncated") || msg.contains("cannot read")),
        "{msg}"
    );

    let folder = dir.path().join("video");
    let episode = folder.join("episode_0");
    std::fs::create_dir_all(&episode).expect("mkdir");
    image::RgbImage::new(16, 16)
        .save(episode.join("000.png"))
        .expect("png");
    image::RgbImage::new(20, 20)
        .save(episode.join("001.png"))
        .expect("png");
    let msg = load_error(&folder, false);
    assert!(
        msg.contains("001.png") && msg.contains("is 20x20") && msg.contains("must have one size"),
        "{msg}"
    );
    std::fs::write(episode.join("001.png"), b"not a png").expect("write");
    let msg = load_error(&folder, false);
    assert!(msg.contains("001.png") && msg.contains("corrupt"), "{msg}");
}

#[test]
fn frame_folders_and_weighted_sources_pretrain_together() {
    let _serial = common::training_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let video = dir.path().join("video");
    for e in 0..2 {
        let scene = scenes::scene(scenes::PRETRAIN_LOOKS[1], 14, 50 + e, false);
        let episode = video.join(format!("ep{e}"));
        std::fs::create_dir_all(&episode).expect("mkdir");
        for t in 0..scene.steps {
            let frame = scene.frames[t * SIZE * SIZE * 3..(t + 1) * SIZE * SIZE * 3].to_vec();
            image::RgbImage::from_raw(SIZE as u32, SIZE as u32, frame)
                .expect("rgb")
                .save(episode.join(format!("{t:04}.png")))
                .expect("png");
        }
    }
    let hdf5_path = dir.path().join("robot.hdf5");
    scenes::write_target(&hdf5_path, 2, 14, 9);
    let sources = vec![
        SourceSpec {
            path: video.clone(),
            weight: 3.0,
        },
        spec(&hdf5_path),
    ];
    let mut o = options(
        Phase::Pretrain,
        sources,
        Start::Fresh(Box::new(tiny_config())),
        &dir.path().join("out"),
        20,
        &dir.path().join("flow"),
    );
    o.checkpoint_every = 20;
    let report = train(&o).expect("pretrain on mixed sources");
    assert_eq!(report.step, 20);
    // The sampler follows the weights: about 3 of every 4 windows come from the video.
    let loaded: Vec<lps::data::source::Source> = o
        .sources
        .iter()
        .map(|s| {
            lps::data::source::load(
                s,
                &lps::data::source::LoadOptions {
                    cameras: vec!["cam".into()],
                    image_size: 16,
                    with_actions: false,
                    with_flow: true,
                    flow_cache: dir.path().join("flow"),
                    proprio: Vec::new(),
                    targets: Vec::new(),
                },
            )
            .expect("load")
            .0
        })
        .collect();
    let sampler = lps::data::sampler::Sampler::new(&loaded, 12, 0).expect("sampler");
    let from_video = (0..2000).filter(|i| sampler.window(*i, 0).0 == 0).count();
    assert!(
        (1350..1650).contains(&from_video),
        "{from_video} of 2000 windows from the weight-3 source"
    );
    assert_eq!(
        sampler.window(7, 1),
        sampler.window(7, 1),
        "deterministic for a seed"
    );
}

#[test]
fn the_shared_robosuite_datasets_read_flow_and_train() {
    let _serial = common::training_lock();
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/robosuite");
    let panda = shared.join("lift_panda_5.hdf5");
    assert!(
        panda.exists(),
        "the shared fixtures are expected beside the clone at {}",
        shared.display()
    );
    let cameras = vec![
        "agentview_image".to_string(),
        "robot0_eye_in_hand_image".to_string(),
    ];
    let dir = tempfile::tempdir().expect("tempdir");
    let options = lps::data::source::LoadOptions {
        cameras: cameras.clone(),
        image_size: 32,
        with_actions: true,
        with_flow: true,
        flow_cache: dir.path().join("flow"),
        proprio: Vec::new(),
        targets: Vec::new(),
    };
    let (source, computed) =
        lps::data::source::load(&spec(&panda), &options).expect("read the real robomimic layout");
    assert_eq!(source.episodes.len(), 5);
    assert_eq!(computed, 5);
    for episode in &source.episodes {
        let t = episode.len() as i64;
        assert_eq!(episode.frames.size(), vec![t, 2, 3, 32, 32]);
        assert_eq!(episode.actions.as_ref().map(|a| a.size()), Some(vec![t, 7]));
        assert_eq!(episode.rewards.as_ref().map(|r| r.size()), Some(vec![t]));
        let flow = episode.flow.as_ref().expect("flow");
        assert_eq!(flow.size(), vec![t - 1, 4, 32, 32]);
        // The arm moves: the wrist camera sees motion in every episode.
        let wrist_motion = flow
            .narrow(1, 2, 2)
            .abs()
            .mean(tch::Kind::Float)
            .double_value(&[]);
        assert!(
            wrist_motion > 0.01,
            "{}: mean wrist flow {wrist_motion}",
            episode.name
        );
    }
    let (_, again) = lps::data::source::load(&spec(&panda), &options).expect("cached");
    assert_eq!(again, 0, "the second load reads the flow cache");

    let mut sizes = Preset::Tiny.config();
    sizes.image_size = 32;
    let config = BundleConfig::untrained(Preset::Tiny, sizes, cameras, 7, 0);
    let iiwa = shared.join("lift_iiwa_5.hdf5");
    let ur5e = shared.join("lift_ur5e_5.hdf5");
    let out = dir.path().join("pre");
    let mut o = options_for(
        Phase::Pretrain,
        vec![spec(&iiwa), spec(&ur5e)],
        Start::Fresh(Box::new(config)),
        &out,
        10,
        &dir.path().join("flow"),
    );
    o.checkpoint_every = 10;
    train(&o).expect("pretrain on the real embodiments");
    let mut o = options_for(
        Phase::Finetune,
        vec![spec(&panda)],
        Start::From {
            dir: out,
            targets: None,
        },
        &dir.path().join("fine"),
        10,
        &dir.path().join("flow"),
    );
    o.checkpoint_every = 10;
    let report = train(&o).expect("finetune on the real Panda demos");
    assert_eq!(report.step, 10);
    assert!(report.last_losses["reward"].is_finite());
}

fn options_for(
    phase: Phase,
    sources: Vec<SourceSpec>,
    start: Start,
    out: &Path,
    steps: u64,
    cache: &Path,
) -> TrainOptions {
    TrainOptions {
        batch: 4,
        seq_len: 8,
        ..options(phase, sources, start, out, steps, cache)
    }
}

/// `--precision bf16` learns what f32 learns on the same data and seed: both losses fall by 3x
/// over 300 pretraining steps, the final losses agree within 10%, the master weights stay f32,
/// and the precision and the profile are recorded.
#[test]
fn bf16_training_learns_what_f32_learns() {
    let _serial = common::training_lock();
    tch::set_num_threads(1);
    let data = data();
    let run = |precision: lps::api::Precision, name: &str| {
        let out = data.dir.path().join(name);
        let report = train(&TrainOptions {
            precision,
            profile: true,
            ..options(
                Phase::Pretrain,
                data.pretrain.iter().map(|p| spec(p)).collect(),
                Start::Fresh(Box::new(tiny_config())),
                &out,
                300,
                &data.dir.path().join("flow"),
            )
        })
        .expect("pretrain");
        (report, out)
    };
    let (f32_report, _) = run(lps::api::Precision::F32, "f32");
    let (bf16_report, bf16_out) = run(lps::api::Precision::Bf16, "bf16");
    for report in [&f32_report, &bf16_report] {
        let (first, last) = (report.first_losses["loss"], report.last_losses["loss"]);
        assert!(
            last < first / 3.0,
            "loss must fall by 3x: {first} -> {last}"
        );
    }
    let (exact, mixed) = (
        f32_report.last_losses["loss"],
        bf16_report.last_losses["loss"],
    );
    assert!(
        (mixed - exact).abs() < 0.1 * exact,
        "bf16 final loss {mixed} vs f32 {exact}"
    );
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(bf16_out.join("config.json")).expect("config"))
            .expect("json");
    let phases = config["training"]["phases"].as_array().expect("phases");
    assert_eq!(phases.last().expect("a phase")["precision"], "bf16");
    let weights = lps::bundle::read_tensors(&bf16_out.join("model.safetensors")).expect("weights");
    assert!(weights.values().all(|t| t.kind() == tch::Kind::Float));
    let profile = bf16_report.profile.expect("profile");
    for phase in [
        "data",
        "encoder",
        "observe",
        "decoder",
        "backward",
        "optimizer",
    ] {
        assert!(
            profile["ms_per_step"][phase]
                .as_f64()
                .is_some_and(|ms| ms > 0.0),
            "{phase} missing from {profile}"
        );
    }
    assert!(bf16_out.join("profile.json").exists());
}

/// Finetuning with proprioception (`--proprio pos:2`, the blob's recorded position): the
/// statistics are the data's mean and spread, the proprioception loss falls by 3x, a file
/// without the key is refused naming it, and the bundle records what it reads.
#[test]
fn finetuning_with_proprioception_learns_to_reconstruct_it() {
    let _serial = common::training_lock();
    let data = data();
    let out = data.dir.path().join("proprio");
    let target = data.target.display().to_string();
    let cache = data.dir.path().join("flow").display().to_string();
    let mut reads = tiny_finetune();
    reads.extend(["--proprio", "pos:2", "--proprio-weight", "10"]);
    let run = short_finetune(&reads, &target, &out.display().to_string(), "200", &cache);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let config: BundleConfig =
        serde_json::from_slice(&std::fs::read(out.join("config.json")).expect("config.json"))
            .expect("config");
    let proprio = config
        .proprio
        .expect("the bundle records its proprioception");
    assert_eq!(
        (proprio.keys, proprio.dims),
        (vec!["pos".to_string()], vec![2])
    );
    assert_eq!(proprio.normalization.method, "meanstd");
    // The blob stays within 2..=13 px: its mean is mid-canvas, its spread a few pixels.
    for (shift, scale) in proprio
        .normalization
        .shift
        .iter()
        .zip(&proprio.normalization.scale)
    {
        assert!(
            (5.0..10.0).contains(shift) && (1.0..5.0).contains(scale),
            "{shift} {scale}"
        );
    }
    let losses = logged_losses(&out, "proprio");
    let (first, last) = (losses[0], losses[losses.len() - 1]);
    assert!(last < first / 3.0, "proprio loss {first} -> {last}");

    // Data without the key: refused, naming the file, the key and the expected shape.
    let lacking = data.dir.path().join("embodiment_0.hdf5");
    let lacking_out = data.dir.path().join("lacking").display().to_string();
    let run = short_finetune(
        &reads,
        &lacking.display().to_string(),
        &lacking_out,
        "1",
        &cache,
    );
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        stderr.contains("embodiment_0.hdf5") && stderr.contains("obs/pos"),
        "{stderr}"
    );
}

#[test]
fn a_bundle_grows_a_targets_decoder_that_learns_what_it_never_reads() {
    let _serial = common::training_lock();
    let data = data();
    let target = data.target.display().to_string();
    let cache = data.dir.path().join("flow").display().to_string();
    let path = |name: &str| data.dir.path().join(name).display().to_string();
    let (base, grown) = (path("base"), path("grown"));
    let made = short_finetune(&tiny_finetune(), &target, &base, "10", &cache);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );

    // The blob's position, which the model reads only through its pixels, as a target.
    let grow = [
        "finetune",
        "--from",
        &base,
        "--target",
        "pos:2",
        "--target-weight",
        "10",
    ];
    let made = short_finetune(&grow, &target, &grown, "200", &cache);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let config: BundleConfig = serde_json::from_slice(
        &std::fs::read(Path::new(&grown).join("config.json")).expect("config.json"),
    )
    .expect("config");
    let targets = config.targets.expect("the bundle records its targets");
    assert_eq!(
        (targets.keys, targets.dims, targets.normalization.method),
        (vec!["pos".to_string()], vec![2], "meanstd".to_string())
    );
    assert_eq!(config.proprio, None, "a target is not an input");
    let tensors =
        lps::bundle::read_tensors(&Path::new(&grown).join("model.safetensors")).expect("weights");
    assert!(tensors.keys().any(|k| k.starts_with("decoder.targets.")));
    let losses = logged_losses(Path::new(&grown), "targets");
    let (first, last) = (losses[0], losses[losses.len() - 1]);
    assert!(last < first / 3.0, "targets loss {first} -> {last}");
    let inspect = lps_output(&["inspect", &grown]);
    let shown = String::from_utf8_lossy(&inspect.stdout);
    assert!(
        shown.contains("targets         pos:2 (training only)"),
        "{shown}"
    );

    // A bundle that reconstructs other targets is refused, naming both layouts.
    let other = ["finetune", "--from", &grown, "--target", "pos:1"];
    let refused = short_finetune(&other, &target, &path("other"), "1", &cache);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains("pos:2") && stderr.contains("pos:1"),
        "{stderr}"
    );

    // Data without the key: refused, naming the file and the key.
    let lacking = data
        .dir
        .path()
        .join("embodiment_0.hdf5")
        .display()
        .to_string();
    let mut reads = tiny_finetune();
    reads.extend(["--target", "pos:2"]);
    let made = short_finetune(&reads, &lacking, &path("lacking"), "1", &cache);
    let stderr = String::from_utf8_lossy(&made.stderr);
    assert!(!made.status.success());
    assert!(
        stderr.contains("embodiment_0.hdf5")
            && stderr.contains("obs/pos")
            && stderr.contains("targets"),
        "{stderr}"
    );
}

/// `lps finetune` to the end, as the reconstruction tests run it: [`finetune_words`] with
/// batch 8 and a log line every 20 steps.
fn short_finetune(
    extra: &[&str],
    data: &str,
    out: &str,
    steps: &str,
    cache: &str,
) -> std::process::Output {
    lps_output(&finetune_words(extra, data, out, steps, "8", "20", cache))
}

/// The values a run in DIR logged under KEY in its losses.jsonl, in step order.
fn logged_losses(dir: &Path, key: &str) -> Vec<f64> {
    std::fs::read_to_string(dir.join("losses.jsonl"))
        .expect("losses")
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v[key].as_f64())
        .collect()
}
