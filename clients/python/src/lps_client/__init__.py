"""lps_client: talk to lps, the Latent Policy Steering service, from Python policy servers."""

from lps_client.client import AsyncClient, Client, ImagineResult, ScoreResult, Security, SteerResult
from lps_client.convert import Confidence, ModelInfo, Timing, Work
from lps_client.ensemble import Ensemble, EnsembleResult
from lps_client.errors import DeadlineExceeded, InvalidRequest, LpsError, Overloaded, ServerError, Unauthenticated, Unavailable
from lps_client.sampler_server import serve_policy
from lps_client.samples import write_policy_samples
from lps_client.steered import SteeredPolicy

__all__ = [
    "AsyncClient", "Client", "Confidence", "Ensemble", "EnsembleResult", "ImagineResult", "ModelInfo", "ScoreResult", "Security", "SteerResult", "Timing", "SteeredPolicy", "Work", "serve_policy", "write_policy_samples",
    "LpsError", "InvalidRequest", "Overloaded", "DeadlineExceeded", "Unavailable", "Unauthenticated", "ServerError",
]
