//! Test harness: the real `lps` binary on 127.0.0.1 with port 0, a real tonic channel to it,
//! and synthetic datasets (`scenes`).
#![allow(dead_code)]

pub mod scenes;

use lps::wire::proto::{self, steering_client::SteeringClient};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use tonic::transport::Channel;

/// The two cameras of every test bundle.
pub const CAMERAS: [&str; 2] = ["agentview_image", "robot0_eye_in_hand_image"];

/// Runs `lps` with `args`, panicking with its stderr on failure.
pub fn lps(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_lps"))
        .args(args)
        .output()
        .expect("run lps");
    assert!(
        out.status.success(),
        "lps {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Writes an untrained bundle of `preset` with the test cameras and 7-dim actions.
pub fn init_bundle(dir: &Path, preset: &str) {
    let dir = dir.to_str().expect("utf-8 path");
    lps(&[
        "init",
        "--preset",
        preset,
        "--action-dim",
        "7",
        "--camera",
        CAMERAS[0],
        "--camera",
        CAMERAS[1],
        "--out",
        dir,
    ]);
}

/// A running `lps serve`; killed on drop unless it already exited.
pub struct Server {
    /// The process.
    pub child: Child,
    /// `http://127.0.0.1:PORT` of the gRPC listener.
    pub grpc: String,
    /// `127.0.0.1:PORT` of the metrics listener.
    pub metrics: String,
    /// Scratch directory holding the bundle and the log.
    pub dir: tempfile::TempDir,
}

impl Server {
    /// Starts `lps serve` on a fresh `tiny` bundle with `extra` flags; returns once bound.
    pub fn start(extra: &[&str]) -> Server {
        Self::start_preset("tiny", extra)
    }

    /// Starts `lps serve` on a fresh bundle of `preset`.
    pub fn start_preset(preset: &str, extra: &[&str]) -> Server {
        Self::start_prepared(|bundle| init_bundle(bundle, preset), extra)
    }

    /// Starts `lps serve` on the bundle that `make_bundle` writes into the given folder.
    pub fn start_prepared(make_bundle: impl FnOnce(&Path), extra: &[&str]) -> Server {
        let dir = tempfile::tempdir().expect("tempdir");
        let bundle = dir.path().join("bundle");
        make_bundle(&bundle);
        let ready = dir.path().join("ready.json");
        let log = std::fs::File::create(dir.path().join("server.log")).expect("log file");
        let child = Command::new(env!("CARGO_BIN_EXE_lps"))
            .args([
                "serve",
                "--model",
                bundle.to_str().expect("utf-8"),
                "--addr",
                "127.0.0.1:0",
                "--metrics-addr",
                "127.0.0.1:0",
            ])
            .arg("--ready-file")
            .arg(&ready)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("spawn lps serve");
        let started = Instant::now();
        let text = loop {
            if let Ok(text) = std::fs::read_to_string(&ready) {
                break text;
            }
            assert!(
                started.elapsed() < Duration::from_secs(30),
                "server did not bind within 30 s"
            );
            std::thread::sleep(Duration::from_millis(10));
        };
        let addrs: serde_json::Value = serde_json::from_str(&text).expect("ready file is JSON");
        let grpc = format!("http://{}", addrs["grpc"].as_str().expect("grpc addr"));
        let metrics = addrs["metrics"].as_str().expect("metrics addr").to_string();
        Server {
            child,
            grpc,
            metrics,
            dir,
        }
    }

    /// A client channel to the server.
    pub async fn channel(&self) -> Channel {
        Channel::from_shared(self.grpc.clone())
            .expect("uri")
            .connect()
            .await
            .expect("connect")
    }

    /// A Steering client.
    pub async fn client(&self) -> SteeringClient<Channel> {
        SteeringClient::new(self.channel().await)
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20)
    }

    /// Waits until health reports SERVING for lps.v1.Steering.
    pub async fn wait_serving(&self) {
        let mut health = tonic_health::pb::health_client::HealthClient::new(self.channel().await);
        let started = Instant::now();
        loop {
            let request = tonic_health::pb::HealthCheckRequest {
                service: "lps.v1.Steering".into(),
            };
            if let Ok(reply) = health.check(request).await
                && reply.into_inner().status
                    == tonic_health::pb::health_check_response::ServingStatus::Serving as i32
            {
                return;
            }
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "not SERVING within 60 s; log:\n{}",
                self.log()
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// The server's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("server.log")).unwrap_or_default()
    }

    /// Sends SIGTERM.
    pub fn terminate(&self) {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("kill");
        assert!(status.success());
    }

    /// Waits for the process to exit (at most `limit`).
    pub fn wait_exit(&mut self, limit: Duration) -> ExitStatus {
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return status;
            }
            assert!(
                started.elapsed() < limit,
                "server did not exit within {limit:?}; log:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The Prometheus text of `/metrics`, over a plain HTTP/1.1 request.
    pub fn scrape(&self) -> String {
        use std::io::{Read, Write};
        let mut stream = std::net::TcpStream::connect(&self.metrics).expect("connect metrics");
        write!(
            stream,
            "GET /metrics HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
            self.metrics
        )
        .expect("send");
        let mut text = String::new();
        stream.read_to_string(&mut text).expect("read");
        assert!(text.starts_with("HTTP/1.1 200"), "{text}");
        text
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Deterministic noise in [0, 1).
pub struct Noise(pub u64);

impl Noise {
    /// The next value.
    pub fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// A raw-pixel observation of `size x size` images for the test cameras.
pub fn observation(seed: u64, size: u32) -> proto::Observation {
    let mut noise = Noise(seed * 31 + 7);
    proto::Observation {
        images: CAMERAS
            .iter()
            .map(|camera| proto::CameraImage {
                camera: camera.to_string(),
                image: Some(proto::camera_image::Image::Raw(proto::RawImage {
                    height: size,
                    width: size,
                    pixels: (0..size * size * 3)
                        .map(|_| (noise.next() * 255.0) as u8)
                        .collect(),
                })),
            })
            .collect(),
        history: Vec::new(),
        proprio: Vec::new(),
    }
}

/// `[b, h, 7]` plans in [-1, 1] as a packed tensor, and the values.
pub fn plans(seed: u64, b: usize, h: usize) -> (proto::Tensor, Vec<f32>) {
    let mut noise = Noise(seed * 131 + 1);
    let values: Vec<f32> = (0..b * h * 7).map(|_| noise.next() * 2.0 - 1.0).collect();
    (lps::wire::pack(&[b, h, 7], &values), values)
}

/// Decodes a float32 tensor message.
pub fn unpack(tensor: &proto::Tensor) -> Vec<f32> {
    tensor
        .data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// A scratch path inside `dir`.
pub fn path_in(dir: &Path, name: &str) -> PathBuf {
    dir.join(name)
}

/// Held by every test of a binary that trains in-process, writes HDF5 files or spawns `lps`:
/// libtorch's random generator and thread count are process-wide (seeded runs then give the same
/// numbers however the harness schedules them), and HDF5 opens files without close-on-exec, so
/// a child spawned while another test thread has a file open for writing inherits that file's
/// lock and later opens of it fail with EAGAIN ("unable to lock file").
#[allow(dead_code)]
pub fn training_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
