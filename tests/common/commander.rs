//! A commander started in-process for API tests: no status line, no plots,
//! its run folder a temporary one that lives as long as it does.

use std::net::SocketAddr;
use std::time::Duration;
use swarmcore::commander::config::MissionConfig;
use swarmcore::commander::service::{self, Handle, RunOptions};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// A running commander.
pub struct Running {
    /// Its handle (status, events, the API's address, the control loop).
    pub handle: Handle,
    cancel: CancellationToken,
    _tracker: TaskTracker,
    _dir: tempfile::TempDir,
}

impl Running {
    /// Starts `cfg` (its `[api] bind` should be `127.0.0.1:0`).
    pub async fn start(cfg: MissionConfig) -> Self {
        let dir = tempfile::tempdir().expect("run folder");
        let cancel = CancellationToken::new();
        let tracker = TaskTracker::new();
        let mut ro = RunOptions::new(dir.path().to_path_buf());
        ro.status_line = false;
        ro.plots = false;
        let handle = service::start(cfg, ro, cancel.clone(), &tracker).await.expect("start");
        Self { handle, cancel, _tracker: tracker, _dir: dir }
    }

    /// Where the API listens.
    pub fn api(&self) -> SocketAddr {
        self.handle.api_addr.expect("api enabled")
    }

    /// Stops it the way a signal does, waiting (bounded) for the loop.
    pub async fn stop(self) {
        self.cancel.cancel();
        let _ = tokio::time::timeout(Duration::from_secs(10), self.handle.task).await;
    }
}
