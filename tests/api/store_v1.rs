//! Files on users' disks still load: a data directory written by the server before its job
//! records changed (`tests/fixtures/store-v1`, see its README) answers every read and
//! submission exactly as that server answered, and again after a restart on the files this
//! server rewrote.

use std::path::Path;

use afdi::service::Limits;
use serde_json::Value;

use crate::helpers::{TestApp, spawn_app_in};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/store-v1");

/// Stands for a value of the run itself (a load time, a new job's id).
const ANY: &str = "<any>";

/// Copies the files under `from` into `to` (the store's layout: one level of directories).
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for entry in std::fs::read_dir(from).expect("read dir").flatten() {
        let path = entry.path();
        let target = to.join(entry.file_name());
        if path.is_dir() {
            copy_tree(&path, &target);
        } else {
            std::fs::copy(&path, &target).expect("copy");
        }
    }
}

/// `expected` with each `"<any>"` replaced by the value `actual` has there (when not null).
fn fill_any(expected: &Value, actual: &Value) -> Value {
    match (expected, actual) {
        (Value::String(s), a) if s == ANY && !a.is_null() => a.clone(),
        (Value::Object(e), Value::Object(a)) => Value::Object(
            e.iter()
                .map(|(k, v)| (k.clone(), a.get(k).map_or(v.clone(), |a| fill_any(v, a))))
                .collect(),
        ),
        (Value::Array(e), Value::Array(a)) if e.len() == a.len() => {
            Value::Array(e.iter().zip(a).map(|(e, a)| fill_any(e, a)).collect())
        }
        _ => expected.clone(),
    }
}

/// Sends each recorded request and checks the answer.
async fn replay(app: &TestApp, exchanges: &Value, round: &str) {
    let exchanges = exchanges.as_array().expect("exchanges");
    assert!(!exchanges.is_empty());
    for x in exchanges {
        let method: reqwest::Method = x["method"].as_str().expect("method").parse().expect("m");
        let path = x["path"].as_str().expect("path");
        let mut request = app
            .client
            .request(method.clone(), format!("{}{path}", app.url));
        if !x["body"].is_null() {
            request = request.json(&x["body"]);
        }
        let response = request.send().await.expect("request");
        let status = response.status().as_u16();
        let text = response.text().await.expect("body");
        let what = format!("{round}: {method} {path}");
        assert_eq!(u64::from(status), x["status"], "{what}: {text}");
        if x["sse"] == true {
            assert_eq!(text, x["response"].as_str().expect("text"), "{what}");
        } else {
            let actual: Value = serde_json::from_str(&text).expect("json");
            assert_eq!(actual, fill_any(&x["response"], &actual), "{what}");
        }
    }
}

#[tokio::test]
async fn a_data_directory_of_the_previous_format_answers_the_same() {
    let answers: Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{FIXTURE}/answers.json")).expect("answers.json"),
    )
    .expect("answers json");
    let dir = tempfile::tempdir().expect("tempdir");
    copy_tree(&Path::new(FIXTURE).join("data"), dir.path());

    let app = spawn_app_in(dir.path(), Limits::default()).await;
    replay(&app, &answers["reads"], "first load").await;
    app.shutdown().await;

    // the loader rewrote the records that were queued or running; all load again
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    replay(&app, &answers["reads"], "after a restart").await;
    replay(&app, &answers["writes"], "submissions").await;
    app.shutdown().await;
}
