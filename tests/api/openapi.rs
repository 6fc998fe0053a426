//! The committed OpenAPI document is what the server serves, and it documents every error.

use serde_json::Value;

use crate::helpers::{TOKEN, spawn_configured};

const COMMITTED: &str = include_str!("../../openapi/openapi.json");

/// The committed document is the one of a server with a token and the default limits.
#[tokio::test]
async fn the_committed_document_matches_the_served_one() {
    let app = spawn_configured(|a| a.security.token = Some(TOKEN.parse().expect("token"))).await;
    let r = app.get("/openapi.json").await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/json");
    let served = r.text().await.expect("text");
    let committed: Value = serde_json::from_str(COMMITTED).expect("committed JSON");
    let served_json: Value = serde_json::from_str(&served).expect("served JSON");
    assert!(
        committed == served_json,
        "openapi/openapi.json is stale: regenerate it with\n    cargo run --release -- openapi > openapi/openapi.json"
    );
    assert_eq!(
        served, COMMITTED,
        "same document, different formatting: regenerate it"
    );
}

#[test]
fn every_operation_declares_problem_responses() {
    let spec: Value = serde_json::from_str(COMMITTED).expect("JSON");
    assert_eq!(spec["openapi"], "3.1.0");
    let paths = spec["paths"].as_object().expect("paths");
    let mut operations = 0;
    for (path, item) in paths {
        for (method, op) in item.as_object().expect("item") {
            operations += 1;
            let responses = op["responses"].as_object().expect("responses");
            for range in ["4XX", "5XX"] {
                assert!(
                    responses.contains_key(range),
                    "{method} {path} lacks {range}"
                );
            }
            for (code, response) in responses {
                if code.starts_with('4') || code.starts_with('5') {
                    let resolved = match response["$ref"].as_str() {
                        Some(r) => {
                            let name = r.rsplit('/').next().expect("name");
                            &spec["components"]["responses"][name]
                        }
                        None => response,
                    };
                    assert!(
                        resolved["content"]["application/problem+json"].is_object(),
                        "{method} {path} {code} is not problem+json"
                    );
                }
            }
            if op.get("requestBody").is_some() {
                for code in ["400", "413", "415", "422"] {
                    assert!(responses.contains_key(code), "{method} {path} lacks {code}");
                }
            }
        }
    }
    assert!(operations >= 17, "{operations} operations");
    let case_ids = &spec["components"]["schemas"]["CaseId"]["enum"];
    let expected: Vec<String> = afdi_core::model::cases::all()
        .iter()
        .map(|p| p.spec().id.clone())
        .collect();
    assert_eq!(case_ids, &serde_json::json!(expected));
}
