//! Synthetic robomimic datasets with known dynamics, written by the tests themselves.
//!
//! A scene is a soft blob ("the embodiment") moving on a 16x16 dark canvas. Embodiments
//! differ in colour and size and in how they move: pretraining embodiments drift with smooth
//! random velocities (no actions are recorded); the target embodiment moves by
//! `1.2 px * action` with 2-dim actions in [-1, 1], gets reward 1 on the right third of the
//! canvas, and its episodes end with a done flag.
#![allow(dead_code)]

use std::path::Path;

/// Canvas side.
pub const SIZE: usize = 16;

/// One embodiment's look.
#[derive(Debug, Clone, Copy)]
pub struct Look {
    /// RGB colour.
    pub color: [f32; 3],
    /// Blob radius in pixels.
    pub radius: f32,
}

/// The looks of the pretraining embodiments and of the target.
pub const PRETRAIN_LOOKS: [Look; 3] = [
    Look {
        color: [1.0, 0.2, 0.2],
        radius: 1.6,
    },
    Look {
        color: [0.2, 1.0, 0.3],
        radius: 2.2,
    },
    Look {
        color: [0.3, 0.4, 1.0],
        radius: 1.3,
    },
];
/// The target robot.
pub const TARGET_LOOK: Look = Look {
    color: [1.0, 0.9, 0.2],
    radius: 1.8,
};

/// One episode.
pub struct Scene {
    /// `[T, S, S, 3]` uint8.
    pub frames: Vec<u8>,
    /// `[T, 2]` actions (target only).
    pub actions: Option<Vec<f64>>,
    /// `[T, 2]` the blob's position at each frame, in pixels: its "proprioception", written
    /// as `obs/pos` beside the actions.
    pub positions: Vec<f64>,
    /// Steps.
    pub steps: usize,
}

struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn render(look: Look, x: f32, y: f32, out: &mut Vec<u8>) {
    for py in 0..SIZE {
        for px in 0..SIZE {
            let d2 = (px as f32 - x).powi(2) + (py as f32 - y).powi(2);
            let intensity = (-d2 / (2.0 * look.radius * look.radius)).exp();
            for c in 0..3 {
                out.push((20.0 + 235.0 * intensity * look.color[c]).min(255.0) as u8);
            }
        }
    }
}

/// An episode of `steps` frames; with `actions`, the blob follows them.
pub fn scene(look: Look, steps: usize, seed: u64, actions: bool) -> Scene {
    let mut rng = Rng(seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407)
        | 1);
    let (mut x, mut y) = (3.0 + rng.unit() * 10.0, 3.0 + rng.unit() * 10.0);
    let (mut vx, mut vy) = (rng.unit() * 2.0 - 1.0, rng.unit() * 2.0 - 1.0);
    let mut frames = Vec::with_capacity(steps * SIZE * SIZE * 3);
    let mut recorded = Vec::new();
    let mut positions = Vec::new();
    for _ in 0..steps {
        render(look, x, y, &mut frames);
        positions.extend([x as f64, y as f64]);
        vx = (0.8 * vx + 0.5 * (rng.unit() * 2.0 - 1.0)).clamp(-1.0, 1.0);
        vy = (0.8 * vy + 0.5 * (rng.unit() * 2.0 - 1.0)).clamp(-1.0, 1.0);
        // Bounce off the walls so the blob stays in view.
        if x + 1.2 * vx < 2.0 || x + 1.2 * vx > 13.0 {
            vx = -vx;
        }
        if y + 1.2 * vy < 2.0 || y + 1.2 * vy > 13.0 {
            vy = -vy;
        }
        recorded.push(vx as f64);
        recorded.push(vy as f64);
        x += 1.2 * vx;
        y += 1.2 * vy;
    }
    Scene {
        frames,
        actions: actions.then_some(recorded),
        positions,
        steps,
    }
}

/// Writes `scenes` as a robomimic file with one camera `cam`; with actions, also rewards
/// (1 where the blob is on the right third) and dones.
pub fn write_robomimic(path: &Path, scenes: &[Scene]) {
    let file = hdf5::File::create(path).expect("create hdf5");
    let data = file.create_group("data").expect("data group");
    for (i, scene) in scenes.iter().enumerate() {
        let demo = data.create_group(&format!("demo_{i}")).expect("demo");
        let obs = demo.create_group("obs").expect("obs");
        obs.new_dataset::<u8>()
            .shape([scene.steps, SIZE, SIZE, 3])
            .create("cam")
            .expect("cam")
            .write_raw(&scene.frames)
            .expect("write frames");
        if let Some(actions) = &scene.actions {
            obs.new_dataset::<f64>()
                .shape([scene.steps, 2])
                .create("pos")
                .expect("pos")
                .write_raw(&scene.positions)
                .expect("write positions");
            demo.new_dataset::<f64>()
                .shape([scene.steps, 2])
                .create("actions")
                .expect("actions")
                .write_raw(actions)
                .expect("write actions");
            let mut x = Vec::new();
            // Reward from the rendered frame: is the brightest column on the right third?
            for t in 0..scene.steps {
                let frame = &scene.frames[t * SIZE * SIZE * 3..(t + 1) * SIZE * SIZE * 3];
                let mut best = (0u32, 0usize);
                for px in 0..SIZE {
                    let col: u32 = (0..SIZE).map(|py| frame[(py * SIZE + px) * 3] as u32).sum();
                    if col > best.0 {
                        best = (col, px);
                    }
                }
                x.push(if best.1 >= 11 { 1.0f64 } else { 0.0 });
            }
            demo.new_dataset::<f64>()
                .shape([scene.steps])
                .create("rewards")
                .expect("rewards")
                .write_raw(&x)
                .expect("write rewards");
            let mut dones = vec![0.0f64; scene.steps];
            dones[scene.steps - 1] = 1.0;
            demo.new_dataset::<f64>()
                .shape([scene.steps])
                .create("dones")
                .expect("dones")
                .write_raw(&dones)
                .expect("write dones");
        }
    }
    drop(data);
    file.close().expect("close the hdf5 file");
}

/// Pretraining data: `per_look` episodes of each pretraining embodiment, in one file each.
pub fn write_pretraining(dir: &Path, per_look: usize, steps: usize) -> Vec<std::path::PathBuf> {
    PRETRAIN_LOOKS
        .iter()
        .enumerate()
        .map(|(i, look)| {
            let path = dir.join(format!("embodiment_{i}.hdf5"));
            let scenes: Vec<Scene> = (0..per_look)
                .map(|e| scene(*look, steps, (i * 1000 + e) as u64, false))
                .collect();
            write_robomimic(&path, &scenes);
            path
        })
        .collect()
}

/// The target robot's demos.
pub fn write_target(path: &Path, episodes: usize, steps: usize, seed: u64) {
    let scenes: Vec<Scene> = (0..episodes)
        .map(|e| scene(TARGET_LOOK, steps, seed * 7919 + e as u64, true))
        .collect();
    write_robomimic(path, &scenes);
}

/// An expert episode of the target robot: it moves right towards the goal (the right third)
/// with small noise, `action = (vx, vy)`, position clamped to the canvas.
pub fn expert_scene(steps: usize, seed: u64) -> Scene {
    let mut rng = Rng(seed.wrapping_mul(6364136223846793005).wrapping_add(99) | 1);
    let (mut x, mut y) = (2.0 + rng.unit() * 3.0, 3.0 + rng.unit() * 10.0);
    let mut frames = Vec::with_capacity(steps * SIZE * SIZE * 3);
    let mut actions = Vec::new();
    let mut positions = Vec::new();
    for _ in 0..steps {
        render(TARGET_LOOK, x, y, &mut frames);
        positions.extend([x as f64, y as f64]);
        let vx = 0.7 + 0.2 * (rng.unit() * 2.0 - 1.0);
        let vy = 0.3 * (rng.unit() * 2.0 - 1.0);
        actions.push(vx as f64);
        actions.push(vy as f64);
        x = (x + 1.2 * vx).clamp(2.0, 13.0);
        y = (y + 1.2 * vy).clamp(2.0, 13.0);
    }
    Scene {
        frames,
        actions: Some(actions),
        positions,
        steps,
    }
}

/// Deterministic noise in [-1, 1) for tests.
pub fn noise(seed: u64) -> impl FnMut() -> f32 {
    let mut rng = Rng(seed.wrapping_mul(0x9e3779b97f4a7c15) | 1);
    move || rng.unit() * 2.0 - 1.0
}
