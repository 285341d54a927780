//! Peers that hang without closing their connections, as a crashed host or a network partition
//! leaves them: an actor, then the advisor, then the learner is stopped with SIGSTOP for at
//! least 30 s and continued. Real `selftransfer advisor`, `learner` and `actor` processes on
//! loopback ports.
//!
//! HTTP/2 keep-alive must find each hung peer while it is still stopped, and the other side let
//! its connections go: a server no longer holds its end of a hung actor's connections, and a
//! hung server's own sockets show CLOSE_WAIT (its clients closed them; it cannot while
//! stopped). Read from the kernel's socket table in /proc, so Linux only.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

use selftransfer_e2e::{
    KillOnDrop, Service, free_port, learner_status as status, signal, start_pendulum_advisor,
};
use selftransfer_proto::v1 as pb;

/// How long each peer hangs, at the least (the keep-alive finds it within 20 s).
const HANG: Duration = Duration::from_secs(30);

/// How long to wait for any one event before the test fails.
const PATIENCE: Duration = Duration::from_secs(120);

/// The TCP states of /proc/net/tcp that matter here.
const ESTABLISHED: u8 = 0x01;
const CLOSE_WAIT: u8 = 0x08;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Socket {
    inode: u64,
    local_port: u16,
    remote_port: u16,
    state: u8,
}

/// The TCP sockets that process `pid` holds open (loopback IPv4 and IPv6).
fn sockets(pid: u32) -> Vec<Socket> {
    let inodes: BTreeSet<u64> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|dir| {
            dir.filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
                .filter_map(|link| {
                    let link = link.to_string_lossy().into_owned();
                    link.strip_prefix("socket:[")?
                        .strip_suffix(']')?
                        .parse()
                        .ok()
                })
                .collect()
        })
        .unwrap_or_default();
    let port = |address: &str| u16::from_str_radix(address.rsplit(':').next()?, 16).ok();
    ["/proc/net/tcp", "/proc/net/tcp6"]
        .iter()
        .filter_map(|table| std::fs::read_to_string(table).ok())
        .flat_map(|text| {
            text.lines()
                .skip(1)
                .filter_map(|line| {
                    let f: Vec<&str> = line.split_whitespace().collect();
                    Some(Socket {
                        local_port: port(f.get(1)?)?,
                        remote_port: port(f.get(2)?)?,
                        state: u8::from_str_radix(f.get(3)?, 16).ok()?,
                        inode: f.get(9)?.parse().ok()?,
                    })
                })
                .collect::<Vec<_>>()
        })
        .filter(|s| inodes.contains(&s.inode))
        .collect()
}

/// Waits, while `pid` is stopped, until every socket in `watched` is in CLOSE_WAIT: the peer
/// at the other end closed it. Returns how long that took.
async fn closed_by_peers(pid: u32, watched: &[Socket], what: &str) -> Duration {
    assert!(!watched.is_empty(), "{what}: no connections to watch");
    let start = Instant::now();
    loop {
        let now = sockets(pid);
        let open: Vec<&Socket> = watched
            .iter()
            .filter(|w| {
                now.iter()
                    .any(|s| s.inode == w.inode && s.state != CLOSE_WAIT)
            })
            .collect();
        if open.is_empty() {
            return start.elapsed();
        }
        if start.elapsed() > PATIENCE {
            let ss = std::process::Command::new("ss").args(["-tnoi"]).output();
            let ss = ss.map(|o| String::from_utf8_lossy(&o.stdout).into_owned());
            panic!(
                "{what}: still open after {:?}: {open:?}\n{}",
                start.elapsed(),
                ss.unwrap_or_default()
            );
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Waits, while the client `pid` is stopped, until no server in `servers` (pid, port) holds
/// its end of any of the client's connections in `watched` any more: keep-alive found the hung
/// client and the server let the connection go. Returns how long that took.
async fn released_by_servers(watched: &[Socket], servers: &[(u32, u16)], what: &str) -> Duration {
    assert!(!watched.is_empty(), "{what}: no connections to watch");
    let start = Instant::now();
    loop {
        let held: Vec<(u32, Socket)> = servers
            .iter()
            .flat_map(|&(pid, port)| {
                sockets(pid).into_iter().filter_map(move |s| {
                    let client = watched
                        .iter()
                        .any(|w| w.remote_port == port && w.local_port == s.remote_port);
                    (s.local_port == port && client).then_some((pid, s))
                })
            })
            .collect();
        if held.is_empty() {
            return start.elapsed();
        }
        if start.elapsed() > PATIENCE {
            panic!("{what}: still held after {:?}: {held:?}", start.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Sleeps out the rest of `HANG` since `since`.
async fn hold(since: Instant) {
    if let Some(rest) = HANG.checked_sub(since.elapsed()) {
        tokio::time::sleep(rest).await;
    }
}

fn actor(learner_port: u16, advisor_port: u16, name: &str, metrics: &str) -> KillOnDrop {
    let child = std::process::Command::new(selftransfer_e2e::binary())
        .args([
            "actor",
            "--learner",
            &format!("127.0.0.1:{learner_port}"),
            "--advisor",
            &format!("127.0.0.1:{advisor_port}"),
            "--envs",
            "1",
            "--name",
            name,
            "--metrics-listen",
            metrics,
        ])
        .env("RUST_LOG", "error")
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("starting an actor");
    KillOnDrop(child)
}

/// A counter of an actor's /metrics.
fn actor_counter(metrics: &str, name: &str) -> u64 {
    let text = selftransfer_e2e::http_get(metrics, "/metrics");
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("selftransfer_actor_{name}_total ")))
        .and_then(|v| v.trim().parse::<f64>().ok())
        .unwrap_or_else(|| panic!("no {name} in {text}")) as u64
}

async fn wait_for(
    port: u16,
    what: &str,
    done: impl Fn(&pb::StatusResponse) -> bool,
) -> pb::StatusResponse {
    selftransfer_e2e::wait_for_status(port, what, PATIENCE, done).await
}

/// `pid`'s established connections to any of `ports`.
fn connections_to(pid: u32, ports: &[u16]) -> Vec<Socket> {
    sockets(pid)
        .into_iter()
        .filter(|s| s.state == ESTABLISHED && ports.contains(&s.remote_port))
        .collect()
}

/// The server `pid`'s established connections on `port` from the clients `clients`.
fn connections_from(pid: u32, port: u16, clients: &[u32]) -> Vec<Socket> {
    let client_ports: BTreeSet<u16> = clients
        .iter()
        .flat_map(|&c| connections_to(c, &[port]))
        .map(|s| s.local_port)
        .collect();
    sockets(pid)
        .into_iter()
        .filter(|s| {
            s.state == ESTABLISHED && s.local_port == port && client_ports.contains(&s.remote_port)
        })
        .collect()
}

/// Every completed Pendulum episode has exactly its 200 steps: no transition came twice.
fn assert_whole_episodes(run: &Path) {
    let mut rows = csv::Reader::from_path(run.join("metrics.csv")).unwrap();
    let lengths: Vec<u32> = rows
        .records()
        .map(|r| r.unwrap()[3].parse().unwrap())
        .collect();
    assert!(!lengths.is_empty());
    assert!(lengths.iter().all(|&l| l == 200), "{lengths:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_actor_the_advisor_and_the_learner_each_hang_30_s_and_nothing_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let token = dir.path().join("token");
    std::fs::write(&token, "hang-token").unwrap();
    let run = dir.path().join("run");
    let (advisor_port, learner_port) = (free_port(), free_port());
    let advisor = start_pendulum_advisor(&format!("127.0.0.1:{advisor_port}"), &token, &[]);
    let learner = Service::start(&[
        "learner",
        "--listen",
        &format!("127.0.0.1:{learner_port}"),
        "--advisor-addr",
        &format!("127.0.0.1:{advisor_port}"),
        "--admin-token-file",
        token.to_str().unwrap(),
        "--env",
        "pendulum",
        "--method",
        "st-pi",
        "--preset",
        "sb3",
        "--seed",
        "9",
        // Far more than the test takes on any machine: the run never ends under it.
        "--steps",
        "10000000",
        "--advisor-episodes",
        "2",
        "--candidates",
        "256",
        "--hidden",
        "32,32",
        "--threads",
        "1",
        "--batch-transitions",
        "7",
        "--actor-timeout-s",
        "2",
        "--checkpoint-every-steps",
        "1000000",
        "--out",
        run.to_str().unwrap(),
    ]);
    let metrics: Vec<String> = (0..3)
        .map(|_| format!("127.0.0.1:{}", free_port()))
        .collect();
    let a1 = actor(learner_port, advisor_port, "a1", &metrics[0]);
    let mut a2 = actor(learner_port, advisor_port, "a2", &metrics[1]);
    wait_for(learner_port, "the switch and both actors", |s| {
        s.advisor_version == 1 && s.live_actors == 2
    })
    .await;
    let advised = |i: usize| actor_counter(&metrics[i], "advised_steps");
    let start = Instant::now();
    while advised(0) == 0 || advised(1) == 0 {
        assert!(start.elapsed() < PATIENCE, "the actors were never advised");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // 1. An actor hangs. The learner times it out and drops only its unfinished episode, a
    //    replacement registers at once, and the servers' keep-alive closes the hung actor's
    //    connections; continued, it registers again.
    let a2_pid = a2.0.id();
    let watched = connections_to(a2_pid, &[learner_port, advisor_port]);
    let before = status(learner_port).await.unwrap();
    let stopped = Instant::now();
    signal(a2_pid, "STOP");
    let timed_out = wait_for(learner_port, "the hung actor's time-out", |s| {
        s.live_actors == 1
    })
    .await;
    assert!(
        timed_out.dropped_transitions - before.dropped_transitions < 200,
        "{before:?} -> {timed_out:?}"
    );
    let a3 = actor(learner_port, advisor_port, "a3", &metrics[2]);
    wait_for(learner_port, "the replacement", |s| s.live_actors == 2).await;
    let servers = [
        (learner.child.id(), learner_port),
        (advisor.child.id(), advisor_port),
    ];
    let found = released_by_servers(&watched, &servers, "the hung actor's connections").await;
    hold(stopped).await;
    signal(a2_pid, "CONT");
    wait_for(learner_port, "the continued actor", |s| {
        s.live_actors == 3 && s.env_steps > timed_out.env_steps
    })
    .await;
    eprintln!(
        "actor hang: {} connections let go by the servers {:.1} s into the hang; {} steps dropped",
        watched.len(),
        found.as_secs_f64(),
        timed_out.dropped_transitions - before.dropped_transitions
    );

    // 2. The advisor hangs. The actors act alone on its deadline and count it, the learner's
    //    steps go on, the actors' keep-alive closes their connections to it, and they are
    //    advised again soon after it continues.
    let actors = [a1.0.id(), a2_pid, a3.0.id()];
    let advisor_pid = advisor.child.id();
    let watched = connections_from(advisor_pid, advisor_port, &actors);
    let before = status(learner_port).await.unwrap();
    let stopped = Instant::now();
    signal(advisor_pid, "STOP");
    wait_for(learner_port, "steps while the advisor hangs", |s| {
        s.fallback_steps > before.fallback_steps + 100 && s.env_steps > before.env_steps + 100
    })
    .await;
    let found = closed_by_peers(
        advisor_pid,
        &watched,
        "the actors' connections to the advisor",
    )
    .await;
    hold(stopped).await;
    let during = status(learner_port).await.unwrap();
    let advised_before: Vec<u64> = (0..3).map(advised).collect();
    signal(advisor_pid, "CONT");
    let continued = Instant::now();
    while (0..3).any(|i| advised(i) <= advised_before[i]) {
        assert!(
            continued.elapsed() < PATIENCE,
            "the actors were not advised again"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    eprintln!(
        "advisor hang: {} connections closed by the actors {:.1} s into the hang; {} fallback \
         steps; every actor advised again {:.1} s after SIGCONT",
        watched.len(),
        found.as_secs_f64(),
        during.fallback_steps - before.fallback_steps,
        continued.elapsed().as_secs_f64()
    );

    // 3. The learner hangs. The actors' keep-alive closes their connections to it; continued,
    //    it times no actor out for the time it could not listen, drops nothing, and the
    //    actors' batches (resent with their sequence numbers) go on without duplicates.
    let learner_pid = learner.child.id();
    let watched = connections_from(learner_pid, learner_port, &actors);
    let before = status(learner_port).await.unwrap();
    let stopped = Instant::now();
    signal(learner_pid, "STOP");
    let found = closed_by_peers(
        learner_pid,
        &watched,
        "the actors' connections to the learner",
    )
    .await;
    hold(stopped).await;
    signal(learner_pid, "CONT");
    let after = wait_for(learner_port, "steps after the learner's hang", |s| {
        s.env_steps > before.env_steps + 300
    })
    .await;
    assert_eq!(after.live_actors, 3, "{before:?} -> {after:?}");
    assert_eq!(
        after.dropped_transitions, before.dropped_transitions,
        "{before:?} -> {after:?}"
    );
    // Each actor process counts the steps it took; the learner inserted or dropped each at
    // most once (the rest wait in unsent batches).
    let s = status(learner_port).await.unwrap();
    let taken: u64 = (0..3).map(|i| actor_counter(&metrics[i], "steps")).sum();
    assert!(
        s.env_steps + s.dropped_transitions <= taken,
        "{s:?}, {taken} steps taken"
    );
    assert_whole_episodes(&run);
    eprintln!(
        "learner hang: {} connections closed by the actors {:.1} s into the hang; {} duplicate \
         batches refused after it",
        watched.len(),
        found.as_secs_f64(),
        after.duplicate_batches - before.duplicate_batches
    );
    drop(a1);
    a2.kill();
    drop(a3);
}
