//! The WebSocket side of the operator's server: the browser's upgrade request to `/api/ws`
//! as `operator::server::answer` checks it (token in the query — the browser's WebSocket
//! cannot send headers —, `Upgrade: websocket`, `Sec-WebSocket-Key`, the
//! `Sec-WebSocket-Accept` value). After the upgrade the server only sends (status text
//! frames, depth binary frames) and reads nothing the browser sends, so the handshake is all
//! of the browser's WebSocket input that the operator's code handles.
//!
//! Input: `TOKEN NUL REQUEST`, or `REQUEST` alone (no token): `TOKEN` is configured as
//! `server.access_token` when the config accepts it (`OperatorConfig::check`: ≥ 16 printable
//! ASCII characters), `REQUEST` is raw request bytes as for `operator_http`. Runs: the request
//! as it is (the checks of `operator_http`), then the request as the UI's `connect()` makes
//! it: `GET /api/ws?token=encodeURIComponent(TOKEN)` with the request's headers but no
//! `Authorization` — which must be upgraded whenever the upgrade headers are there.
#![no_main]

#[path = "operator_common.rs"]
mod common;

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use operator::config::OperatorConfig;
use operator::server::Answer;
use tiny_http::Method;

fuzz_target!(|data: &[u8]| {
    let (token, raw) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (&[][..], data),
    };
    let Some(mut req) = common::parse_request(raw) else {
        return;
    };
    let token = std::str::from_utf8(token).unwrap_or("");
    let mut whole = OperatorConfig::default();
    whole.server = common::config(token);
    if whole.check(Path::new("operator.toml")).is_err() {
        whole.server.access_token.clear();
    }
    let cfg = whole.server;
    let answer = common::run(&cfg, &req);
    common::check(&cfg, raw, &req, answer);

    // The UI's connect(): new WebSocket(`/api/ws${token ? `?token=${encodeURIComponent(token)}` : ''}`).
    req.method = Method::Get;
    req.url = if cfg.access_token.is_empty() {
        "/api/ws".to_string()
    } else {
        format!(
            "/api/ws?token={}",
            common::encode_uri_component(&cfg.access_token)
        )
    };
    // From the UI's own page: its origin, a loopback Host.
    req.headers.retain(|h| {
        !h.field.equiv("Authorization") && !h.field.equiv("Origin") && !h.field.equiv("Host")
    });
    for (k, v) in [("Host", "127.0.0.1:8088"), ("Origin", "http://127.0.0.1:8088")] {
        req.headers
            .push(tiny_http::Header::from_bytes(k.as_bytes(), v.as_bytes()).expect("a header"));
    }
    let upgrade_headers = req
        .header("Upgrade")
        .is_some_and(|u| u.eq_ignore_ascii_case("websocket"))
        && req.header("Sec-WebSocket-Key").is_some();
    let answer = common::run(&cfg, &req);
    match (&answer, upgrade_headers) {
        (Answer::Upgrade { .. }, true) => {}
        (Answer::Respond(r), false) => assert_eq!(r.status_code().0, 400),
        (a, _) => panic!("the UI's WebSocket request answered {a:?}"),
    }
});
