//! `swarmcore ctl`: a small blocking client of a running commander's API,
//! and the [`Client`] it is built on (usable from scripts and tests).

use serde_json::{json, Value};

/// A blocking API client.
#[derive(Debug, Clone)]
pub struct Client {
    base: String,
    token: Option<String>,
    agent: ureq::Agent,
}

/// Errors of talking to the API (transport level; HTTP errors are answers).
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server could not be reached or the answer was not readable.
    #[error("{url}: {message}")]
    Transport {
        /// The URL.
        url: String,
        /// What went wrong.
        message: String,
    },
}

impl Client {
    /// A client of the API at `base` (e.g. `http://127.0.0.1:8710`).
    pub fn new(base: &str, token: Option<String>) -> Self {
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(std::time::Duration::from_secs(15)))
            .build()
            .into();
        Self { base: base.trim_end_matches('/').to_string(), token, agent }
    }

    fn finish(
        url: &str,
        r: Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<(u16, Value), ClientError> {
        let mut resp =
            r.map_err(|e| ClientError::Transport { url: url.to_string(), message: e.to_string() })?;
        let status = resp.status().as_u16();
        let text = resp
            .body_mut()
            .read_to_string()
            .map_err(|e| ClientError::Transport { url: url.to_string(), message: e.to_string() })?;
        let v = serde_json::from_str(&text).unwrap_or(Value::String(text));
        Ok((status, v))
    }

    /// GET `path`: (HTTP status, JSON body).
    pub fn get(&self, path: &str) -> Result<(u16, Value), ClientError> {
        let url = format!("{}{path}", self.base);
        Self::finish(&url, self.agent.get(&url).call())
    }

    /// POST `body` to `path`: (HTTP status, JSON body).
    pub fn post(&self, path: &str, body: &Value) -> Result<(u16, Value), ClientError> {
        let url = format!("{}{path}", self.base);
        let mut req = self.agent.post(&url).header("Content-Type", "application/json");
        if let Some(t) = &self.token {
            req = req.header("Authorization", &format!("Bearer {t}"));
        }
        Self::finish(&url, req.send(body.to_string()))
    }
}

/// Arguments of `swarmcore ctl`.
#[derive(Debug, clap::Args)]
pub struct CtlArgs {
    /// The commander's API.
    #[arg(long, default_value = "http://127.0.0.1:8710")]
    pub api: String,
    /// Bearer token (when the commander has one).
    #[arg(long)]
    pub token: Option<String>,
    /// The site that owns the vehicles (`[cluster]`): the commander
    /// forwards the command to it (`ctl --site B hold 3` holds B/3). Every
    /// command that names vehicles takes it; a group's new target needs
    /// none, it reaches every site.
    #[arg(long)]
    pub site: Option<String>,
    /// What to do.
    #[command(subcommand)]
    pub command: CtlCommand,
}

/// `swarmcore ctl` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum CtlCommand {
    /// Print the mission status (JSON).
    Status,
    /// Start a mission waiting with `--start manual`.
    Start,
    /// Send UAVs to a target as a new group: `dispatch 3 --to 0,90`.
    Dispatch {
        /// Sysids.
        #[arg(required = true, num_args = 1..)]
        uavs: Vec<u32>,
        /// Target `north,east` metres.
        #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
        to: [f64; 2],
    },
    /// Give a group a new target: `target 1 --to 50,60`.
    Target {
        /// Group id.
        group: u32,
        /// Target `north,east` metres.
        #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
        to: [f64; 2],
    },
    /// Bring UAVs into a group (nearest when no --group).
    Join {
        /// Sysids.
        #[arg(required = true, num_args = 1..)]
        uavs: Vec<u32>,
        /// Group id.
        #[arg(long)]
        group: Option<u32>,
    },
    /// Take UAVs out of the swarm (they hold).
    Release {
        /// Sysids (none: all).
        uavs: Vec<u32>,
    },
    /// Brake in place (all, or the given sysids).
    Hold {
        /// Sysids (none: all).
        uavs: Vec<u32>,
    },
    /// Fly on after hold.
    Resume {
        /// Sysids (none: all).
        uavs: Vec<u32>,
    },
    /// Land (staggered).
    Land {
        /// Sysids (none: all).
        uavs: Vec<u32>,
    },
    /// Return to launch (staggered).
    Rtl {
        /// Sysids (none: all).
        uavs: Vec<u32>,
    },
    /// Emergency stop: force-disarm UAVs in the air (they fall).
    Kill {
        /// Sysids (at least one; there is no kill-all).
        #[arg(required = true, num_args = 1..)]
        uavs: Vec<u32>,
        /// The same sysids again, comma-separated (`kill 3 4 --confirm 3,4`).
        #[arg(long, required = true)]
        confirm: String,
    },
}

fn parse_point(s: &str) -> Result<[f64; 2], String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("`{s}`: expected NORTH,EAST"))?;
    let n = a.trim().parse::<f64>().map_err(|e| format!("`{a}`: {e}"))?;
    let e = b.trim().parse::<f64>().map_err(|e| format!("`{b}`: {e}"))?;
    Ok([n, e])
}

/// Entry point of `swarmcore ctl`.
pub fn ctl(args: CtlArgs) -> anyhow::Result<()> {
    let c = Client::new(&args.api, args.token);
    let names_vehicles =
        !matches!(args.command, CtlCommand::Status | CtlCommand::Start | CtlCommand::Target { .. });
    if args.site.is_some() && !names_vehicles {
        anyhow::bail!(
            "--site names the site that owns the vehicles: status, start and target take none (a group's new \
             target given on any site reaches every site)"
        );
    }
    let site = args.site;
    let sel = |uavs: Vec<u32>| match &site {
        Some(site) => json!({ "uavs": uavs, "site": site }),
        None => json!({ "uavs": uavs }),
    };
    let (status, body) = match args.command {
        CtlCommand::Status => c.get("/v1/status")?,
        CtlCommand::Start => c.post("/v1/start", &json!({}))?,
        CtlCommand::Dispatch { uavs, to } => {
            let mut body = sel(uavs);
            body["target"] = json!(to);
            c.post("/v1/dispatch", &body)?
        }
        CtlCommand::Target { group, to } => {
            c.post(&format!("/v1/groups/{group}/target"), &json!({"target": to}))?
        }
        CtlCommand::Join { uavs, group } => {
            let mut body = sel(uavs);
            body["group"] = json!(group);
            c.post("/v1/join", &body)?
        }
        CtlCommand::Release { uavs } => c.post("/v1/release", &sel(uavs))?,
        CtlCommand::Hold { uavs } => c.post("/v1/hold", &sel(uavs))?,
        CtlCommand::Resume { uavs } => c.post("/v1/resume", &sel(uavs))?,
        CtlCommand::Land { uavs } => c.post("/v1/land", &sel(uavs))?,
        CtlCommand::Rtl { uavs } => c.post("/v1/rtl", &sel(uavs))?,
        CtlCommand::Kill { uavs, confirm } => {
            let mut body = sel(uavs);
            body["confirm"] = json!(confirm);
            c.post("/v1/kill", &body)?
        }
    };
    println!("{}", serde_json::to_string_pretty(&body)?);
    if status >= 400 {
        anyhow::bail!("HTTP {status}: {}", body.get("error").and_then(Value::as_str).unwrap_or("error"));
    }
    Ok(())
}
