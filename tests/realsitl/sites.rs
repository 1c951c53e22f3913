//! One mission from two sites, each a commander with its own real
//! ArduCopter fleet: their groups' paths cross, the truth is the copters'
//! own positions on their spare channels.

use super::*;

/// Site A's group flies from the first two homes (0 and 8 m east) north-east
/// to the flights' TARGET; site B's from the next two (16 and 24 m east)
/// north-west to this: the paths cross about 11 m north of the homes.
const TARGET_B: (f64, f64) = (50.0, -10.0);

fn free_tcp_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a free TCP port");
    l.local_addr().expect("addr").port()
}

/// Site `site`'s mission file: the flights' mission with both groups (A's 0
/// to TARGET, B's 1 to TARGET_B), its own vehicles in `group`, and its
/// `[cluster]` table.
fn site_toml(test: &str, site: &str, vehicles: &[&Vehicle], group: u32, cluster: &str) -> String {
    let mut s = mission_toml(test, &[]);
    s.push_str(&format!(
        "\n[[groups]]\nid = 1\ntarget = [{}, {}]\ncruise_alt_m = 10.0\n",
        TARGET_B.0, TARGET_B.1
    ));
    for v in vehicles {
        s.push_str(&format!(
            "\n[[vehicles]]\nsysid = {}\nendpoint = \"udpin:127.0.0.1:{}\"\nautopilot = \"ardupilot\"\ngroup = {group}\n",
            v.sysid, v.port
        ));
    }
    s.push_str(&format!("\n[cluster]\nsite = \"{site}\"\n{cluster}\n"));
    s
}

/// One site's commander and what it said.
struct Site {
    name: &'static str,
    child: Child,
    lines: mpsc::Receiver<Line>,
    out: Option<std::thread::JoinHandle<String>>,
    log: Vec<Line>,
    exit: Option<std::process::ExitStatus>,
    run_dir: std::path::PathBuf,
}

impl Site {
    fn start(name: &'static str, work: &Path, toml: String) -> Site {
        let config = work.join(format!("site-{name}.toml"));
        std::fs::write(&config, toml).expect("write mission");
        let run_dir = work.join(format!("run-{name}"));
        let (child, lines, out) = spawn_commander(&config, &run_dir).expect("commander");
        Site { name, child, lines, out: Some(out), log: Vec::new(), exit: None, run_dir }
    }

    /// Its new log lines; whether it has exited.
    fn poll(&mut self) -> bool {
        while let Ok(l) = self.lines.try_recv() {
            self.log.push(l);
        }
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        self.exit.is_some()
    }

    /// Stopped (killed if still running), its last lines read; its stdout.
    fn finish(&mut self) -> String {
        if self.exit.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(500)) {
            self.log.push(l);
        }
        self.out.take().and_then(|h| h.join().ok()).unwrap_or_default()
    }

    fn said(&self, kind: &str) -> usize {
        self.log
            .iter()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(&l.text).ok())
            .filter(|v| v["fields"]["kind"] == kind)
            .count()
    }

    fn summary(&self) -> Option<serde_json::Value> {
        let s = std::fs::read_to_string(self.run_dir.join("summary.json")).ok()?;
        serde_json::from_str(&s).ok()
    }
}

/// Two commanders, sites A and B over Zenoh (B connects to A), each with
/// two real ArduCopters: A's group and B's cross on their way; every copter
/// arrives at its group's target, and no pair, across the sites or within
/// one, comes within 3 m by the copters' own positions.
pub fn arducopter_two_sites_two_each_cross_and_all_arrive() {
    let test = "arducopter_two_sites_two_each_cross_and_all_arrive";
    // Instances 57-60: SERIAL1 on TCP 6332-6362, clear of the others'.
    let specs: Vec<Spec> = (57..61).map(|i| Spec { stack: Stack::ArduCopter, instance: i }).collect();
    let Some((work, vehicles, _slot)) = start_fleet(test, &specs, &[], &[], None) else { return };
    let wall = Instant::now();
    let (zenoh_a, zenoh_b) = (free_tcp_port(), free_tcp_port());
    let own_a: Vec<&Vehicle> = vehicles[..2].iter().collect();
    let own_b: Vec<&Vehicle> = vehicles[2..].iter().collect();
    let cluster_a = format!("listen = [\"tcp/127.0.0.1:{zenoh_a}\"]");
    let cluster_b =
        format!("listen = [\"tcp/127.0.0.1:{zenoh_b}\"]\nconnect = [\"tcp/127.0.0.1:{zenoh_a}\"]");
    let mut sites = [
        Site::start("A", work.path(), site_toml(test, "A", &own_a, 0, &cluster_a)),
        Site::start("B", work.path(), site_toml(test, "B", &own_b, 1, &cluster_b)),
    ];
    let site_of = |k: usize| if k < 2 { 0 } else { 1 };
    let target_of = |k: usize| if k < 2 { TARGET } else { TARGET_B };
    let mut m = Measured::default();
    // The closest pair across the sites and within one: (m, sysid, sysid, s).
    let mut closest: [Option<(f64, u8, u8, f64)>; 2] = [None, None];
    let mut samples = 0u64;
    // Bounded: FLIGHT_LIMIT of wall time, 10 Hz.
    while wall.elapsed() < FLIGHT_LIMIT {
        // Every site polled (its log read), then: all exited?
        let exited: Vec<bool> = sites.iter_mut().map(Site::poll).collect();
        if exited.iter().all(|e| *e) {
            break;
        }
        let now = Instant::now();
        let fixes: Vec<Option<Fix>> = vehicles
            .iter()
            .map(|v| {
                v.truth.seen().fix.filter(|f| now.duration_since(f.at) < FRESH && f.rel_alt_m >= AIRBORNE_M)
            })
            .collect();
        for a in 0..fixes.len() {
            for b in a + 1..fixes.len() {
                if let (Some(fa), Some(fb)) = (fixes[a], fixes[b]) {
                    samples += 1;
                    let d = dist(position(&fa, now), position(&fb, now));
                    let c = &mut closest[usize::from(site_of(a) == site_of(b))];
                    if c.is_none_or(|c| d < c.0) {
                        *c = Some((d, vehicles[a].sysid, vehicles[b].sysid, wall.elapsed().as_secs_f64()));
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let flight_s = wall.elapsed().as_secs_f64();
    let outs: Vec<String> = sites.iter_mut().map(Site::finish).collect();
    // The hold mode is held by the autopilots now.
    std::thread::sleep(Duration::from_millis(1500));
    for s in &sites {
        match s.exit {
            Some(e) => m.check(e.success(), format!("site {} exit {e}", s.name)),
            None => {
                m.failures.push(format!("site {} did not finish within {FLIGHT_LIMIT:?}; killed", s.name))
            }
        }
        m.check(s.said("site_joined") >= 1, format!("site {} heard the other site", s.name));
        match s.summary() {
            Some(sum) => {
                let uavs = sum["uavs"].as_array().cloned().unwrap_or_default();
                let arrived = uavs.iter().filter(|u| u["arrived"] == true).count();
                m.check(arrived == 2, format!("site {}: {arrived}/2 arrived by its summary", s.name));
                let cross = &sum["min_separation_cross_site"];
                m.check(
                    cross["distance_m"].as_f64().is_some_and(|d| d >= MIN_SEPARATION_M),
                    format!(
                        "site {}: closest cross-site pair by its plan {:.2} m ({} and {})",
                        s.name,
                        cross["distance_m"].as_f64().unwrap_or(f64::NAN),
                        cross["uav"],
                        cross["remote"]
                    ),
                );
            }
            None => m.failures.push(format!("site {}: no readable summary.json", s.name)),
        }
    }
    let now = Instant::now();
    for (k, v) in vehicles.iter().enumerate() {
        let seen = v.truth.seen();
        match seen.fix.filter(|f| now.duration_since(f.at) < Duration::from_secs(3)) {
            Some(f) => {
                let p = position(&f, f.at);
                let t = target_of(k);
                let d = ((p[0] - t.0).powi(2) + (p[1] - t.1).powi(2)).sqrt();
                m.check(
                    d <= ARRIVAL_RADIUS_M + 1.0,
                    format!(
                        "{}/{} truth: final ({:.1}, {:.1}) m, {d:.1} m from its group's target",
                        sites[site_of(k)].name,
                        v.sysid,
                        p[0],
                        p[1]
                    ),
                );
            }
            None => m.failures.push(format!("#{}: no fresh position on its truth channel", v.sysid)),
        }
        match seen.beat.filter(|b| now.duration_since(b.at) < Duration::from_secs(3)) {
            Some(b) => m.check(
                b.custom_mode == AP_LOITER && b.armed,
                format!("#{} truth: mode {:#x} armed {}", v.sysid, b.custom_mode, b.armed),
            ),
            None => m.failures.push(format!("#{}: no fresh heartbeat on its truth channel", v.sysid)),
        }
    }
    for (c, what) in closest.iter().zip(["cross-site", "same-site"]) {
        match c {
            Some((d, a, b, t)) => m.check(
                *d >= MIN_SEPARATION_M,
                format!("truth: closest {what} pair #{a}-#{b} {d:.2} m at {t:.0} s (min {MIN_SEPARATION_M})"),
            ),
            None => m.failures.push(format!("truth: no {what} pair sampled in flight")),
        }
    }
    m.check(samples > 100, format!("{samples} separation samples"));
    say(&format!(
        "realsitl {test}: flight {flight_s:.0} s wall; {}{}",
        m.notes.join("; "),
        if m.failures.is_empty() { String::new() } else { format!("; FAILED: {}", m.failures.join("; ")) }
    ));
    if !m.failures.is_empty() {
        let stdout = format!("site A:\n{}\nsite B:\n{}", outs[0], outs[1]);
        let mut log: Vec<String> = Vec::new();
        for s in &sites {
            let tail = &s.log[s.log.len().saturating_sub(20)..];
            log.extend(tail.iter().map(|l| format!("{}: {}", s.name, l.text)));
        }
        post_mortem(test, &m.failures, &stdout, &log, &vehicles, work);
    }
    if std::env::var_os("REALSITL_KEEP").is_some() {
        say(&format!("{test}: run folder kept (REALSITL_KEEP): {}", work.keep().display()));
    }
    drop(vehicles);
}
