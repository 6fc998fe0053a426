//! `/diagnose` throughput through a load balancer: nginx (with `deploy/nginx.conf`, its
//! upstreams pointed at local ports) in front of three replicas of one PostgreSQL store,
//! against the same load sent straight to one of them (never asserts on time; prints figures).
//!
//! ```text
//! apt-get install -y nginx-light      # nginx must be on PATH (or in /usr/sbin); the bench
//!                                     # says so and exits 1 without it
//! cargo bench --bench lb_diagnose
//! cargo bench --bench lb_diagnose -- --seconds 10 --connections 64
//! ```
//!
//! A fresh database of the PostgreSQL server `AFDI_TEST_PG` names (without it, a throwaway
//! cluster started by `.ci/pg-cluster.sh` for this process), three release `afdi serve`
//! replicas on it, a three-tank Ds design and a 2000-run training on the first one, and a wait
//! until every replica answers `/diagnose` with that classifier. nginx then runs in the
//! foreground from a temporary prefix with `deploy/nginx.conf` as committed, except: its three
//! `server afdi-…:8080` upstream lines point at the replicas' ports, it listens on a free
//! loopback port, and it keeps its pid, logs and temporary files in the prefix (access log
//! off). The load is `diagnose_load`'s closed loop (each of `--connections` keep-alive
//! connections sends its next request when the answer arrives), for a warm-up second and
//! `--seconds`: first straight to replica 1, then through nginx. The CPU of every process
//! involved (the replicas; nginx's master and workers) is reported per request.
//!
//! Everything shares this machine's cores: the load generator, nginx, three replicas and the
//! database. On one machine nginx adds a hop and its own CPU, so it cannot raise throughput;
//! the figure says what the hop costs.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use afdi::service::store::postgres::test_database;
use serde_json::json;

mod support;
use support::arg;
use support::load::{healthy_measurement, load, report};
use support::server::{Server, cpu_seconds, run_job};

/// nginx on PATH or in /usr/sbin.
fn nginx_binary() -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain([PathBuf::from("/usr/sbin")])
        .map(|d| d.join("nginx"))
        .find(|p| p.is_file())
}

/// deploy/nginx.conf with its upstreams at `ports`, listening on `listen`, everything it writes
/// under `prefix`. Fails when the committed file no longer has the lines it rewrites.
fn nginx_conf(ports: &[u16], listen: u16, prefix: &std::path::Path) -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/nginx.conf");
    let committed = std::fs::read_to_string(path).expect("deploy/nginx.conf");
    let p = prefix.display();
    let mut upstreams = ports.iter();
    let mut listens = 0;
    let mut out = format!("daemon off;\npid {p}/nginx.pid;\nerror_log {p}/error.log warn;\n");
    for line in committed.lines() {
        let t = line.trim_start();
        if t.starts_with("server afdi-") {
            let port = upstreams
                .next()
                .expect("deploy/nginx.conf names more than three upstreams");
            let rest = t
                .split_once(' ')
                .and_then(|(_, r)| r.split_once(' '))
                .map_or(";", |(_, r)| r);
            out.push_str(&format!("        server 127.0.0.1:{port} {rest}\n"));
        } else if t.starts_with("listen 8080;") {
            listens += 1;
            out.push_str(&format!("        listen 127.0.0.1:{listen};\n"));
        } else if t.starts_with("http {") {
            out.push_str(line);
            out.push_str(&format!(
                "\n    access_log off;\n    client_body_temp_path {p}/body;\n    proxy_temp_path {p}/proxy;\n"
            ));
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    assert!(
        upstreams.next().is_none(),
        "deploy/nginx.conf: fewer than three `server afdi-…` upstreams"
    );
    assert_eq!(listens, 1, "deploy/nginx.conf: one `listen 8080;` expected");
    out
}

struct Nginx {
    child: Child,
    _prefix: tempfile::TempDir,
}

impl Drop for Nginx {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Nginx {
    /// The master and its workers.
    fn pids(&self) -> Vec<u32> {
        let master = self.child.id();
        let children = std::fs::read_to_string(format!("/proc/{master}/task/{master}/children"))
            .unwrap_or_default();
        std::iter::once(master)
            .chain(children.split_whitespace().filter_map(|p| p.parse().ok()))
            .collect()
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn start_nginx(bin: &std::path::Path, ports: &[u16]) -> (Nginx, u16) {
    let prefix = tempfile::tempdir().expect("temporary directory");
    let listen = free_port();
    let conf = prefix.path().join("nginx.conf");
    std::fs::write(&conf, nginx_conf(ports, listen, prefix.path())).expect("writes the conf");
    // nginx with its prefix, error log and configuration in the temporary directory
    let nginx = || {
        let mut command = Command::new(bin);
        command
            .arg("-p")
            .arg(prefix.path())
            .arg("-e")
            .arg(prefix.path().join("error.log"))
            .arg("-c")
            .arg(&conf);
        command
    };
    let test = nginx().args(["-t", "-q"]).output().expect("runs nginx -t");
    assert!(
        test.status.success(),
        "nginx -t refuses the configuration: {}",
        String::from_utf8_lossy(&test.stderr)
    );
    let child = nginx()
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starts nginx");
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", listen)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "nginx does not listen on {listen}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    (
        Nginx {
            child,
            _prefix: prefix,
        },
        listen,
    )
}

fn main() {
    let Some(nginx) = nginx_binary() else {
        eprintln!(
            "lb_diagnose: nginx is not installed (not on PATH nor in /usr/sbin); install it (Debian: apt-get install -y nginx-light) and run the bench again"
        );
        std::process::exit(1);
    };
    let seconds = arg("--seconds", 10);
    let connections = arg("--connections", 64) as usize;
    let url = test_database();
    let replicas: Vec<Server> = (0..3)
        .map(|i| Server::start(&["--store", &url, "--replica-name", &format!("r{i}")]))
        .collect();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let client = reqwest::Client::new();
    let body = runtime.block_on(async {
        let base = replicas[0].base();
        let (_, design) = run_job(
            &client,
            &base,
            "/designs",
            &json!({"case": "three-tank", "criterion": "ds"}),
        )
        .await;
        let (_, training) = run_job(
            &client,
            &base,
            "/trainings",
            &json!({"case": "three-tank", "design_id": design["id"], "runs_per_scenario": 2000, "seed": 2019}),
        )
        .await;
        let u = &design["result"]["design"];
        let samples = healthy_measurement(&[
            u["u1"].as_f64().expect("u1"),
            u["u2"].as_f64().expect("u2"),
        ]);
        let body = json!({"case": "three-tank", "samples": samples});
        // every replica answers with the new classifier (LISTEN/NOTIFY) before the load starts
        let id = &training["result"]["classifier_id"];
        for r in &replicas {
            let start = Instant::now();
            loop {
                let answer = client
                    .post(format!("{}/diagnose", r.base()))
                    .json(&body)
                    .send()
                    .await
                    .expect("request");
                if answer.status() == 200
                    && answer.json::<serde_json::Value>().await.expect("json")["classifier_id"] == *id
                {
                    break;
                }
                assert!(start.elapsed() < Duration::from_secs(10), "replica {} lacks the classifier", r.addr);
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
        serde_json::to_vec(&body).expect("body")
    });
    println!(
        "three replicas on PostgreSQL answer with classifier of the three-tank Ds design; /diagnose body {} bytes",
        body.len()
    );

    let ports: Vec<u16> = replicas.iter().map(|r| r.addr.port()).collect();
    let (balancer, listen) = start_nginx(&nginx, &ports);
    let replica_pids: Vec<u32> = replicas.iter().map(|r| r.child.id()).collect();
    runtime.block_on(async {
        let per_replica = |before: &[f64]| -> Vec<String> {
            replica_pids
                .iter()
                .zip(before)
                .map(|(&p, b)| format!("{:.2}", cpu_seconds(p) - b))
                .collect()
        };
        let before: Vec<f64> = replica_pids.iter().map(|&p| cpu_seconds(p)).collect();
        let direct = load(replicas[0].addr, &replica_pids[..1], &body, connections, seconds, None).await;
        report("POST /diagnose straight to one replica, closed loop", &direct, connections);
        println!("    CPU s per replica (warm-up second included): {:?}", per_replica(&before));

        let mut pids = balancer.pids();
        let nginx_processes = pids.len();
        pids.extend(&replica_pids);
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], listen));
        let before: Vec<f64> = replica_pids.iter().map(|&p| cpu_seconds(p)).collect();
        let nginx_before: f64 = balancer.pids().iter().map(|&p| cpu_seconds(p)).sum();
        let through = load(addr, &pids, &body, connections, seconds, None).await;
        let nginx_cpu: f64 = balancer.pids().iter().map(|&p| cpu_seconds(p)).sum::<f64>() - nginx_before;
        report(
            &format!("POST /diagnose through nginx ({nginx_processes} processes) to three replicas, closed loop"),
            &through,
            connections,
        );
        println!(
            "    CPU s per replica: {:?}, nginx {nginx_cpu:.2} s (these include the warm-up second)",
            per_replica(&before)
        );
        println!(
            "SUMMARY /diagnose closed loop from {connections} connections: straight to one replica {:.0} req/s, through nginx to three {:.0} req/s ({} and {} errors)",
            direct.requests as f64 / direct.seconds,
            through.requests as f64 / through.seconds,
            direct.errors,
            through.errors
        );
    });
    drop(balancer);
}
