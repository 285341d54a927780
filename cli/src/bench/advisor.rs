//! `selftransfer bench advisor`: a load generator over real gRPC. Without `--addr` it starts a
//! real advisor server on a loopback port in this process, serving a freshly initialised
//! advisor for the env, so the numbers include the load generator's own CPU use.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use selftransfer_advisor::{AdvisorClient, ServerConfig};
use selftransfer_proto::v1 as pb;
use serde::Serialize;
use tonic::transport::{Channel, Endpoint};

pub struct AdvisorBench {
    pub addr: Option<String>,
    pub env: String,
    pub concurrency: Vec<usize>,
    pub states_per_request: Vec<usize>,
    pub seconds: f64,
    pub candidates: u32,
    /// Offered load in requests/s over all callers (open loop); `None` runs closed loop (each
    /// caller sends its next request as soon as the last one is answered).
    pub rate: Option<f64>,
    pub method: pb::IntersectionMethod,
    /// The in-process server's engine settings (ignored with `addr`).
    pub engine: selftransfer_advisor::EngineConfig,
}

#[derive(Serialize)]
struct CaseResult {
    env: String,
    server: String,
    method: &'static str,
    candidates: u32,
    act_dim: u32,
    concurrency: usize,
    states_per_request: usize,
    /// The open-loop schedule's requests/s (`null`: closed loop).
    offered_qps: Option<f64>,
    seconds: f64,
    requests: u64,
    qps: f64,
    states_per_sec: f64,
    p50_us: u64,
    p99_us: u64,
    errors: u64,
}

pub fn run(b: &AdvisorBench) -> Result<Vec<String>> {
    tch::set_num_threads(1);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let (addr, server) = match &b.addr {
            Some(addr) => (addr.clone(), "remote"),
            None => {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
                let addr = listener.local_addr()?.to_string();
                let mut config = ServerConfig::new(&b.env);
                config.engine = b.engine.clone();
                tokio::spawn(async move {
                    if let Err(e) =
                        selftransfer_advisor::serve(config, listener, std::future::pending()).await
                    {
                        tracing::error!("advisor server failed: {e:#}");
                    }
                });
                (addr, "in-process")
            }
        };
        let info = connect_with_patience(&addr).await?.info().await?;
        let mut lines = Vec::new();
        for &states in &b.states_per_request {
            for &concurrency in &b.concurrency {
                let result =
                    case(b, &addr, server, &info, concurrency.max(1), states.max(1)).await?;
                lines.push(serde_json::to_string(&result)?);
            }
        }
        Ok(lines)
    })
}

/// The in-process server needs a moment to start listening.
async fn connect_with_patience(addr: &str) -> Result<AdvisorClient> {
    let mut last = None;
    for _ in 0..50 {
        match AdvisorClient::connect(addr).await {
            Ok(c) => return Ok(c),
            Err(e) => last = Some(e),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Err(last.expect("at least one attempt")).context("connecting to the advisor")
}

/// What every caller of a case sends: `states` random states a request.
#[derive(Clone, Copy)]
struct Load {
    states: usize,
    obs_dim: usize,
    act_dim: usize,
    method: i32,
    candidates: u32,
}

async fn case(
    b: &AdvisorBench,
    addr: &str,
    server: &str,
    info: &pb::InfoResponse,
    concurrency: usize,
    states: usize,
) -> Result<CaseResult> {
    let (obs_dim, act_dim) = (info.obs_dim as usize, info.act_dim as usize);
    let channels = open_channels(addr, concurrency.min(4)).await?;
    let load = Load {
        states,
        obs_dim,
        act_dim,
        method: b.method as i32,
        candidates: b.candidates,
    };
    // Open loop: caller k sends at start + (k + j C) / rate, j = 0, 1, ...
    let period = b
        .rate
        .map(|r| Duration::from_secs_f64(concurrency as f64 / r));
    run_for(&channels, concurrency, period, load, 0.3).await; // warm up connections, threads and caches
    let (mut latencies, errors, elapsed) =
        run_for(&channels, concurrency, period, load, b.seconds).await;
    latencies.sort_unstable();
    let quantile = |q: f64| -> u64 {
        if latencies.is_empty() {
            return 0;
        }
        latencies[((latencies.len() - 1) as f64 * q).round() as usize]
    };
    let requests = latencies.len() as u64;
    Ok(CaseResult {
        env: b.env.clone(),
        server: server.to_owned(),
        method: b.method.as_str_name(),
        candidates: b.candidates,
        act_dim: act_dim as u32,
        concurrency,
        states_per_request: states,
        offered_qps: b.rate,
        seconds: elapsed,
        requests,
        qps: requests as f64 / elapsed,
        states_per_sec: (requests as usize * states) as f64 / elapsed,
        p50_us: quantile(0.5),
        p99_us: quantile(0.99),
        errors,
    })
}

/// HTTP/2 multiplexes many calls on one connection; a few connections spread the load over
/// the server's I/O threads.
async fn open_channels(addr: &str, connections: usize) -> Result<Vec<Channel>> {
    let uri = format!("http://{addr}");
    let mut channels = Vec::new();
    for _ in 0..connections {
        channels.push(
            Endpoint::from_shared(uri.clone())?
                .tcp_nodelay(true)
                .connect()
                .await?,
        );
    }
    Ok(channels)
}

/// `concurrency` callers for `seconds` (open loop with `period`, closed loop without): every
/// answered request's latency in µs, the failed requests and the seconds it took.
async fn run_for(
    channels: &[Channel],
    concurrency: usize,
    period: Option<Duration>,
    load: Load,
    seconds: f64,
) -> (Vec<u64>, u64, f64) {
    let begin = Instant::now();
    let deadline = begin + Duration::from_secs_f64(seconds);
    let tasks: Vec<_> = (0..concurrency)
        .map(|task| {
            let client = pb::advisor_service_client::AdvisorServiceClient::new(
                channels[task % channels.len()].clone(),
            );
            // (next send time, period) of this caller's schedule, in open loop.
            let schedule = period.map(|p| (begin + p.mul_f64(task as f64 / concurrency as f64), p));
            tokio::spawn(call_until(client, deadline, schedule, task as u64, load))
        })
        .collect();
    let start = Instant::now();
    let mut latencies = Vec::new();
    let mut errors = 0;
    for t in tasks {
        let (l, e) = t.await.expect("load task");
        latencies.extend(l);
        errors += e;
    }
    (latencies, errors, start.elapsed().as_secs_f64())
}

/// One caller: random requests until `deadline`, on its `schedule` in open loop. A request
/// whose caller was still waiting for its previous answer at the scheduled time counts its
/// latency from that time (no coordinated omission); one sent late only because the timer woke
/// late counts from when it was sent.
async fn call_until(
    mut client: pb::advisor_service_client::AdvisorServiceClient<Channel>,
    deadline: Instant,
    mut schedule: Option<(Instant, Duration)>,
    seed: u64,
    load: Load,
) -> (Vec<u64>, u64) {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let (mut latencies_us, mut errors) = (Vec::new(), 0u64);
    while Instant::now() < deadline {
        let mut blocked_since = None;
        if let Some((at, p)) = schedule.as_mut() {
            let due = *at;
            *at += *p;
            if due >= deadline {
                break;
            }
            if Instant::now() < due {
                tokio::time::sleep_until(due.into()).await;
            } else {
                blocked_since = Some(due);
            }
        }
        let request = random_request(&mut rng, &load);
        let start = blocked_since.unwrap_or_else(Instant::now);
        match client.intersect(request).await {
            Ok(_) => latencies_us.push(start.elapsed().as_micros() as u64),
            Err(_) => errors += 1,
        }
    }
    (latencies_us, errors)
}

fn random_request(rng: &mut rand::rngs::SmallRng, load: &Load) -> pb::IntersectRequest {
    let Load {
        states,
        obs_dim,
        act_dim,
        ..
    } = *load;
    pb::IntersectRequest {
        observations: (0..states * obs_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        learner_mean: (0..states * act_dim)
            .map(|_| rng.random_range(-0.5..0.5))
            .collect(),
        learner_log_std: vec![-1.0; states * act_dim],
        method: load.method,
        candidates: Some(load.candidates),
        ..Default::default()
    }
}
