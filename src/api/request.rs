//! What a client asks to have scored and what it gets back, in plain Rust types (no tensors).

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
}

impl Observation {
    /// The current frame alone, no history.
    pub fn current(cameras: Vec<CameraImage>) -> Self {
        Self {
            cameras,
            history: Vec::new(),
        }
    }
}

/// One earlier step: an image per model camera and the action then executed (raw units).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HistoryStep {
    /// The images, one per camera.
    pub cameras: Vec<CameraImage>,
    /// The executed action, `action_dim` values in the policy's raw units.
    pub action: Vec<f32>,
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

/// One observation and its candidate plans.
#[derive(Debug, Clone, Copy)]
pub struct ScoreJob<'a> {
    /// The current observation.
    pub observation: &'a Observation,
    /// The candidate plans for it.
    pub plans: &'a Plans,
}

/// The scores of one job's plans.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreOutput {
    /// One score per plan, in request order.
    pub scores: Vec<f32>,
    /// Index of the highest score (the first one on ties).
    pub best_index: usize,
    /// Per plan, the value of each imagined state, row-major `[B, H]`, when asked for.
    pub step_values: Option<Vec<f32>>,
}
