//! A live policy server (`lps.v1.PolicySampler`) as value training's source of plans.

use tch::Tensor;

/// A connected live policy.
pub struct LivePolicy {
    runtime: tokio::runtime::Runtime,
    client:
        crate::wire::proto::policy_sampler_client::PolicySamplerClient<tonic::transport::Channel>,
    addr: String,
}

impl LivePolicy {
    pub fn connect(addr: &str) -> crate::Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| crate::Error::internal("policy sampler client", e.to_string()))?;
        let client = runtime
            .block_on(
                crate::wire::proto::policy_sampler_client::PolicySamplerClient::connect(
                    addr.to_string(),
                ),
            )
            .map_err(|e| {
                crate::Error::remote(
                    format!("policy sampler {addr}"),
                    format!("cannot reach it: {e}"),
                )
            })?;
        Ok(Self {
            runtime,
            client,
            addr: addr.to_string(),
        })
    }

    /// One plan `[h, A]` for a frame `[cameras, 3, S, S]` uint8.
    pub fn sample(
        &mut self,
        frame: &Tensor,
        cameras: &[String],
        horizon: usize,
        action_dim: usize,
    ) -> crate::Result<Tensor> {
        use crate::wire::proto;
        let images = crate::data::frame_images(frame, cameras)
            .into_iter()
            .map(crate::wire::raw_image)
            .collect();
        let request = proto::SampleRequest {
            observation: Some(proto::Observation {
                images,
                history: Vec::new(),
                proprio: Vec::new(),
            }),
            num_plans: 1,
            horizon: horizon as u32,
        };
        let reply = self
            .runtime
            .block_on(self.client.sample(request))
            .map_err(|status| {
                crate::Error::remote(format!("policy sampler {}", self.addr), status.to_string())
            })?
            .into_inner();
        let plans = reply.plans.ok_or_else(|| {
            crate::Error::remote(
                format!("policy sampler {}", self.addr),
                "reply without plans",
            )
        })?;
        let want = [1, horizon as i64, action_dim as i64];
        if plans.shape.len() != 3
            || plans.shape[0] < 1
            || plans.shape[1] != want[1]
            || plans.shape[2] != want[2]
            || plans.dtype != proto::DType::DtypeFloat32 as i32
        {
            return Err(crate::Error::remote(
                format!("policy sampler {}", self.addr),
                format!(
                    "expected float32 plans [K >= 1, {horizon}, {action_dim}], got shape {:?} dtype {}",
                    plans.shape, plans.dtype
                ),
            ));
        }
        let expected = (plans.shape[0] * want[1] * want[2]) as usize * 4;
        if plans.data.len() != expected {
            return Err(crate::Error::remote(
                format!("policy sampler {}", self.addr),
                format!(
                    "shape {:?} needs {expected} bytes, got {}",
                    plans.shape,
                    plans.data.len()
                ),
            ));
        }
        let values: Vec<f32> = plans
            .data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if values.iter().any(|v| !v.is_finite()) {
            return Err(crate::Error::remote(
                format!("policy sampler {}", self.addr),
                "plans hold NaN or infinite values",
            ));
        }
        Ok(Tensor::from_slice(&values)
            .reshape([plans.shape[0], want[1], want[2]])
            .get(0))
    }
}
