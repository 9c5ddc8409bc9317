//! What a client asks to have scored and what it gets back, in plain Rust types (no tensors).

use crate::config::BundleConfig;

/// One camera's image: `height x width x 3` RGB bytes, row-major. Any size: it is resized to
/// the model's square input.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    /// The camera name, one of the model's (e.g. `agentview_image`).
    pub name: String,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `height * width * 3` bytes.
    pub pixels: Vec<u8>,
}

/// The robot's current observation: one image per model camera (order does not matter), and
/// optionally the steps just before it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observation {
    /// The images, one per camera.
    pub cameras: Vec<CameraImage>,
    /// Recent steps, oldest first, ending with the step just before `cameras`; the start state
    /// of imagination is filtered over them (empty: the current frame alone).
    pub history: Vec<HistoryStep>,
    /// The robot's proprioception now, raw units, the bundle's keys concatenated (empty for a
    /// bundle of cameras alone).
    pub proprio: Vec<f32>,
}

impl Observation {
    /// The current frame alone, no history.
    pub fn current(cameras: Vec<CameraImage>) -> Self {
        Self {
            cameras,
            history: Vec::new(),
            proprio: Vec::new(),
        }
    }

    /// Every image: the current frame's, then the history's, oldest first.
    pub fn images(&self) -> impl Iterator<Item = &CameraImage> {
        self.cameras
            .iter()
            .chain(self.history.iter().flat_map(|step| step.cameras.iter()))
    }

    /// Every image, mutably, in the order of [`Observation::images`].
    pub fn images_mut(&mut self) -> impl Iterator<Item = &mut CameraImage> {
        self.cameras.iter_mut().chain(
            self.history
                .iter_mut()
                .flat_map(|step| step.cameras.iter_mut()),
        )
    }
}

/// One earlier step: an image per model camera and the action then executed (raw units).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HistoryStep {
    /// The images, one per camera.
    pub cameras: Vec<CameraImage>,
    /// The executed action, `action_dim` values in the policy's raw units.
    pub action: Vec<f32>,
    /// The proprioception at that step (like [`Observation::proprio`]).
    pub proprio: Vec<f32>,
}

/// B candidate plans of H actions of A dims in the policy's raw action units, row-major
/// `[B, H, A]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Plans {
    /// B, the number of plans.
    pub count: usize,
    /// H, actions per plan.
    pub horizon: usize,
    /// A, values per action.
    pub action_dim: usize,
    /// `count * horizon * action_dim` values.
    pub values: Vec<f32>,
}

impl Plans {
    /// The values of plan `index` (`horizon * action_dim` of them).
    pub fn plan(&self, index: usize) -> &[f32] {
        let len = self.horizon * self.action_dim;
        &self.values[index * len..(index + 1) * len]
    }
}

/// One observation and its candidate plans, checked against a model's input rules
/// (`api::rules`). The only ways to make one are [`ScoreJob::check`] and [`Checked::job`], so
/// a [`super::Backend`] trusts it and never checks again.
#[derive(Debug, Clone, Copy)]
pub struct ScoreJob<'a> {
    observation: &'a Observation,
    plans: &'a Plans,
    asks: Asks,
}

/// What a job asks of the scorer beyond exact scores.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Asks {
    /// Score within this compute budget (`None`: exactly).
    pub work_fraction: Option<WorkFraction>,
    /// Also return the decoded imagined frames (scored exactly, alone).
    pub frames: bool,
}

/// A request's compute budget: a fraction in (0, 1) of the exact rollout's work (`B x H`
/// imagined plan-steps), honoured by successive halving over the horizon
/// ([`crate::api::budget`]). Made only by [`WorkFraction::new`], which checks the range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkFraction(f64);

impl WorkFraction {
    /// The budget `fraction` of a request: `None` for 0 (the field's default) and 1 or more
    /// (exact scoring: nothing to save); rule `work_fraction` for a negative or non-finite one.
    pub fn new(fraction: f32) -> crate::Result<Option<Self>> {
        if !fraction.is_finite() || fraction < 0.0 {
            return Err(crate::Error::invalid(
                super::rules::Rule::WorkFraction,
                "work_fraction",
                format!("must be 0 (exact) or in (0, 1], got {fraction}"),
            ));
        }
        Ok((fraction > 0.0 && fraction < 1.0).then_some(Self(f64::from(fraction))))
    }

    /// The fraction, in (0, 1).
    pub fn get(self) -> f64 {
        self.0
    }

    /// A fraction the engine computed from a budget in milliseconds; `None` outside (0, 1).
    pub fn computed(fraction: f64) -> Option<Self> {
        (fraction > 0.0 && fraction < 1.0).then_some(Self(fraction))
    }
}

/// A request's compute budget in milliseconds of model time: the server turns it into a
/// [`WorkFraction`] from what its own recent exact calls cost (`serve::engine::cost`). Made
/// only by [`BudgetMs::new`], which checks it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BudgetMs(f64);

impl BudgetMs {
    /// The budget `ms` of a request that also sent `work_fraction`: `None` for 0 (the field's
    /// default); rule `compute_budget_ms` for a negative or non-finite budget, or a positive one
    /// beside a positive `work_fraction` (one budget per request).
    pub fn new(ms: f32, work_fraction: f32) -> crate::Result<Option<Self>> {
        let refuse = |reason: String| {
            Err(crate::Error::invalid(
                super::rules::Rule::ComputeBudget,
                "compute_budget_ms",
                reason,
            ))
        };
        if !ms.is_finite() || ms < 0.0 {
            return refuse(format!(
                "must be 0 (none) or a positive number of milliseconds, got {ms}"
            ));
        }
        if ms > 0.0 && work_fraction > 0.0 {
            return refuse(format!(
                "{ms} was sent together with work_fraction {work_fraction}: set one budget, not both"
            ));
        }
        Ok((ms > 0.0).then_some(Self(f64::from(ms))))
    }

    /// The budget in seconds.
    pub fn seconds(self) -> f64 {
        self.0 / 1e3
    }
}

impl<'a> ScoreJob<'a> {
    /// Checks `observation` and `plans` against `config`'s rules.
    pub fn check(
        observation: &'a Observation,
        plans: &'a Plans,
        config: &BundleConfig,
    ) -> crate::Result<Self> {
        super::rules::validate_observation(observation, config)?;
        super::rules::validate_plans(plans, config)?;
        Ok(Self {
            observation,
            plans,
            asks: Asks::default(),
        })
    }

    /// The same job scored within `budget` (`None`: exactly).
    pub fn within(self, budget: Option<WorkFraction>) -> Self {
        self.asking(Asks {
            work_fraction: budget,
            ..self.asks
        })
    }

    /// The same job, also returning the world model's decoded frames of every imagined step
    /// (scored exactly, alone).
    pub fn with_frames(self) -> Self {
        self.asking(Asks {
            frames: true,
            ..self.asks
        })
    }

    /// The same job asking `asks`.
    pub fn asking(self, asks: Asks) -> Self {
        Self { asks, ..self }
    }

    /// Whether it asks for the imagined frames.
    pub fn wants_frames(&self) -> bool {
        self.asks.frames
    }

    /// The current observation.
    pub fn observation(&self) -> &'a Observation {
        self.observation
    }

    /// The candidate plans for it.
    pub fn plans(&self) -> &'a Plans {
        self.plans
    }

    /// Its compute budget, if it has one (else it is scored exactly).
    pub fn work_fraction(&self) -> Option<WorkFraction> {
        self.asks.work_fraction
    }
}

/// An owned observation and plans that passed the input rules once: what the server's
/// decoding produces and its engine queues; [`Checked::job`] lends it to a backend.
#[derive(Debug)]
pub struct Checked {
    observation: Observation,
    plans: Plans,
    asks: Asks,
}

impl Checked {
    /// Checks `observation` and `plans` against `config`'s rules, taking them.
    pub fn new(
        observation: Observation,
        plans: Plans,
        config: &BundleConfig,
    ) -> crate::Result<Self> {
        ScoreJob::check(&observation, &plans, config)?;
        Ok(Self {
            observation,
            plans,
            asks: Asks::default(),
        })
    }

    /// The same input asking `asks` ([`ScoreJob::asking`]).
    pub fn asking(self, asks: Asks) -> Self {
        Self { asks, ..self }
    }

    /// What it asks of the scorer.
    pub fn asks(&self) -> Asks {
        self.asks
    }

    /// Scores it within `budget` from now on (a budget in milliseconds resolved by the engine).
    pub fn set_work_fraction(&mut self, budget: Option<WorkFraction>) {
        self.asks.work_fraction = budget;
    }

    /// The job to score.
    pub fn job(&self) -> ScoreJob<'_> {
        ScoreJob {
            observation: &self.observation,
            plans: &self.plans,
            asks: self.asks,
        }
    }

    /// The observation.
    pub fn observation(&self) -> &Observation {
        &self.observation
    }

    /// The plans.
    pub fn plans(&self) -> &Plans {
        &self.plans
    }

    /// Applies a backend's [`super::Shrink`] to the images (they stay valid: the rules bound
    /// no image size, and a shrinker keeps every camera).
    pub fn shrink_images(&mut self, shrink: super::Shrink, size: usize) -> crate::Result<()> {
        shrink(&mut self.observation, size)
    }

    /// The plans, handed back.
    pub fn into_plans(self) -> Plans {
        self.plans
    }
}

/// The scores of one job's plans.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreOutput {
    /// One score per plan, in request order.
    pub scores: Vec<f32>,
    /// Index of the highest score (the first one on ties).
    pub best_index: usize,
    /// Per plan, the value of each imagined state, row-major `[B, H]`, when asked for (NaN for
    /// the steps a budgeted job did not imagine).
    pub step_values: Option<Vec<f32>>,
    /// What a budgeted job imagined (`None`: scored exactly).
    pub work: Option<Work>,
    /// The decoded imagined frames, per camera in the model's order, for a job that asked
    /// ([`ScoreJob::with_frames`]).
    pub frames: Option<Vec<ImaginedFrames>>,
    /// Per plan, its imagined end state's similarity to the data (largest cosine with the
    /// bundle's data bank), for exact answers of a bundle with one.
    pub similarity: Option<Vec<f32>>,
    /// Per plan, its mean squared difference per normalized action value from the nearest
    /// chunk the data bank recorded, when the action prior is on (`None` otherwise).
    pub action_distance: Option<Vec<f32>>,
}

/// One camera's decoded imagination: what the world model expects that camera to see after
/// each step of each plan.
#[derive(Debug, Clone, PartialEq)]
pub struct ImaginedFrames {
    /// The camera.
    pub camera: String,
    /// Side of each (square) frame: the model's image size.
    pub size: usize,
    /// `[B, H, size, size, 3]` RGB bytes, row-major.
    pub pixels: Vec<u8>,
}

impl ImaginedFrames {
    /// The `size x size x 3` bytes of plan `plan`'s step `step` (`horizon` steps per plan).
    pub fn frame(&self, plan: usize, step: usize, horizon: usize) -> &[u8] {
        let len = self.size * self.size * 3;
        let at = (plan * horizon + step) * len;
        &self.pixels[at..at + len]
    }
}

/// The work a budgeted job did.
#[derive(Debug, Clone, PartialEq)]
pub struct Work {
    /// Imagined plan-steps over the exact rollout's (`B x H`).
    pub fraction: f32,
    /// Per plan, the horizon steps imagined: `H` for the plans that reached the end (the chosen
    /// one is among them), fewer for those dropped on the way, whose score is their weighted
    /// value over the steps imagined.
    pub steps_imagined: Vec<u32>,
    /// With a budget in milliseconds: the model time the server predicted for this work, ms.
    pub predicted_ms: Option<f32>,
}
