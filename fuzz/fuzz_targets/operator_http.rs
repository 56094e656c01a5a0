//! The operator's HTTP handling (`operator::server::answer`, what the server does with every
//! request tiny_http parsed): the access-token check (header and query), routing, method
//! checks, `?segment=` of the mesh route, command bodies through `api::parse_command` into
//! `api::CommandRequest` and the reply codes, static files of the UI folder (path traversal
//! must be refused), and the checks of a WebSocket upgrade.
//!
//! Input: raw HTTP/1.1 request bytes (request line, headers, empty line, body), split as
//! tiny_http splits them (see `operator_common.rs`). Each request is answered twice: without
//! an access token and with one (`HTTP_TOKEN`, which has characters a URL must encode).
//! Checks on every answer: a known status code, JSON error bodies, no byte of a file outside
//! the UI folder, no answer but 401 to a request that does not carry the token, command
//! replies only for bodies that parse, upgrades only of `GET /api/ws` with the upgrade
//! headers.
#![no_main]

#[path = "operator_common.rs"]
mod common;

use libfuzzer_sys::fuzz_target;

/// The token of the second run (as the seeds carry it).
const HTTP_TOKEN: &str = "rg+fuzz/token=0123456789";

fuzz_target!(|data: &[u8]| {
    let Some(req) = common::parse_request(data) else {
        return;
    };
    for token in ["", HTTP_TOKEN] {
        let cfg = common::config(token);
        let answer = common::run(&cfg, &req);
        common::check(&cfg, data, &req, answer);
    }
});
