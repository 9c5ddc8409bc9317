//! `grpc.health.v1.Health` whose Watch streams end when the server stops.
//!
//! tonic-health's Watch streams run as long as the client keeps them open, and a graceful
//! shutdown waits for every open stream: one health watcher (a load balancer, a sidecar) could
//! hold the drain until SIGKILL. This wrapper serves tonic-health's own service and ends each
//! Watch stream with OK once `stop` turns true; the watcher has already seen NOT_SERVING, which
//! is set before the drain begins.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};
use tokio::sync::watch;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};
use tonic_health::pb::health_server::{Health, HealthServer};
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};
use tonic_health::server::{HealthReporter, HealthService};

/// tonic-health's service with stoppable Watch streams.
pub struct StoppableHealth {
    inner: HealthService,
    stop: watch::Receiver<bool>,
}

/// The reporter that sets statuses, and the service to add to the server; Watch streams end
/// when `stop` becomes true.
pub fn health_service(
    stop: watch::Receiver<bool>,
) -> (HealthReporter, HealthServer<StoppableHealth>) {
    let reporter = HealthReporter::new();
    let server = health_server(&reporter, stop);
    (reporter, server)
}

/// Another service answering from the same `reporter` (the plaintext health-only port).
pub fn health_server(
    reporter: &HealthReporter,
    stop: watch::Receiver<bool>,
) -> HealthServer<StoppableHealth> {
    let inner = HealthService::from_health_reporter(reporter.clone());
    HealthServer::new(StoppableHealth { inner, stop })
}

type WatchStream = Pin<Box<dyn Stream<Item = Result<HealthCheckResponse, Status>> + Send>>;

#[tonic::async_trait]
impl Health for StoppableHealth {
    async fn check(
        &self,
        request: Request<HealthCheckRequest>,
    ) -> Result<Response<HealthCheckResponse>, Status> {
        self.inner.check(request).await
    }

    type WatchStream = WatchStream;

    async fn watch(
        &self,
        request: Request<HealthCheckRequest>,
    ) -> Result<Response<Self::WatchStream>, Status> {
        let updates = self.inner.watch(request).await?.into_inner();
        let mut stop = self.stop.clone();
        let stopped = async move {
            // Ends at true, or when the sender is gone (the server is going away either way).
            let _ = stop.wait_for(|stopped| *stopped).await;
        };
        let stream: WatchStream = Box::pin(UntilStopped {
            updates: Box::pin(updates),
            stopped: Box::pin(stopped),
        });
        Ok(Response::new(stream))
    }
}

/// `updates` until `stopped` resolves, then the end of the stream.
struct UntilStopped<S> {
    updates: Pin<Box<S>>,
    stopped: Pin<Box<dyn Future<Output = ()> + Send>>,
}

impl<S: Stream> Stream for UntilStopped<S> {
    type Item = S::Item;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<S::Item>> {
        if self.stopped.as_mut().poll(cx).is_ready() {
            return Poll::Ready(None);
        }
        self.updates.as_mut().poll_next(cx)
    }
}
