//! The command line's client of the operator's HTTP API: one HTTP/1.1 request per
//! connection (`Connection: close`) on a std `TcpStream`.

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, TcpStream};
use std::time::Duration;

/// A request that got no HTTP answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// No connection.
    #[error(
        "cannot connect to the operator process at {addr}: {source} (is `operator run` running?)"
    )]
    Connect {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The exchange broke off.
    #[error("talking to {addr}: {source}")]
    Io {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The answer is not HTTP.
    #[error("{addr} answered something that is not HTTP: {0}", addr = .1)]
    Malformed(String, SocketAddr),
}

/// An HTTP answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// Status code.
    pub status: u16,
    /// Body (de-chunked).
    pub body: Vec<u8>,
}

/// Why [`command`] got no procedure answer.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    /// No HTTP answer.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// An HTTP answer that is not a command reply.
    #[error("the operator process answered {status}: {body}")]
    Answer {
        /// Status code.
        status: u16,
        /// Body text.
        body: String,
    },
}

/// Posts `req` to `POST /api/command` and returns the procedure's reply (accepted or refused:
/// HTTP 200 or 409).
pub fn command(
    addr: SocketAddr,
    req: &crate::api::CommandRequest,
    token: Option<&str>,
    timeout: Duration,
) -> Result<crate::api::CommandReply, CommandError> {
    let body = serde_json::to_vec(req).expect("a command request serialises");
    let a = request(addr, "POST", "/api/command", Some(&body), token, timeout)?;
    let text = String::from_utf8_lossy(&a.body).into_owned();
    match a.status {
        200 | 409 => serde_json::from_str(&text).map_err(|e| CommandError::Answer {
            status: a.status,
            body: format!("{text} ({e})"),
        }),
        status => Err(CommandError::Answer { status, body: text }),
    }
}

/// Where a client connects for a server bound to `bind:port`: an unspecified bind address
/// (0.0.0.0, ::) is reached on loopback.
pub fn connect_addr(bind: IpAddr, port: u16) -> SocketAddr {
    let ip = match bind {
        IpAddr::V4(v) if v.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(v) if v.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        ip => ip,
    };
    SocketAddr::new(ip, port)
}

/// Sends one request and reads the whole answer.
pub fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&[u8]>,
    token: Option<&str>,
    timeout: Duration,
) -> Result<Answer, ClientError> {
    let mut s = TcpStream::connect_timeout(&addr, timeout)
        .map_err(|source| ClientError::Connect { addr, source })?;
    let io = |source| ClientError::Io { addr, source };
    s.set_read_timeout(Some(timeout)).map_err(io)?;
    s.set_write_timeout(Some(timeout)).map_err(io)?;
    let mut head = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    if let Some(t) = token.filter(|t| !t.is_empty()) {
        head.push_str(&format!("Authorization: Bearer {t}\r\n"));
    }
    if let Some(b) = body {
        head.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).map_err(io)?;
    if let Some(b) = body {
        s.write_all(b).map_err(io)?;
    }
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).map_err(io)?;
    parse_answer(&raw).map_err(|m| ClientError::Malformed(m, addr))
}

/// Parses a complete HTTP/1.1 answer (Content-Length, chunked, or to the end).
pub fn parse_answer(raw: &[u8]) -> Result<Answer, String> {
    let end = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or("no end of headers")?;
    let head = std::str::from_utf8(&raw[..end]).map_err(|_| "headers are not UTF-8")?;
    let mut lines = head.split("\r\n");
    let status_line = lines.next().unwrap_or("");
    let status: u16 = status_line
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| format!("bad status line {status_line:?}"))?;
    let mut chunked = false;
    let mut length: Option<usize> = None;
    for l in lines {
        if let Some((k, v)) = l.split_once(':') {
            let (k, v) = (k.trim(), v.trim());
            if k.eq_ignore_ascii_case("transfer-encoding") && v.eq_ignore_ascii_case("chunked") {
                chunked = true;
            } else if k.eq_ignore_ascii_case("content-length") {
                length = v.parse().ok();
            }
        }
    }
    let rest = &raw[end + 4..];
    let body = if chunked {
        let mut out = Vec::new();
        let mut p = rest;
        loop {
            let nl = p
                .windows(2)
                .position(|w| w == b"\r\n")
                .ok_or("truncated chunk")?;
            let size_text = std::str::from_utf8(&p[..nl]).map_err(|_| "bad chunk size")?;
            let size = usize::from_str_radix(size_text.split(';').next().unwrap_or("").trim(), 16)
                .map_err(|_| format!("bad chunk size {size_text:?}"))?;
            p = &p[nl + 2..];
            if size == 0 {
                break;
            }
            if p.len() < size {
                return Err("truncated chunk".into());
            }
            out.extend_from_slice(&p[..size]);
            p = p.get(size + 2..).unwrap_or(&[]);
        }
        out
    } else if let Some(n) = length {
        rest.get(..n)
            .ok_or("body shorter than Content-Length")?
            .to_vec()
    } else {
        rest.to_vec()
    };
    Ok(Answer { status, body })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_length_chunked_and_plain_answers() {
        let a = parse_answer(b"HTTP/1.1 409 Conflict\r\nContent-Length: 2\r\n\r\n{}xx").unwrap();
        assert_eq!((a.status, a.body.as_slice()), (409, &b"{}"[..]));
        let a = parse_answer(
            b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n3\r\nabc\r\n2\r\nde\r\n0\r\n\r\n",
        )
        .unwrap();
        assert_eq!(a.body, b"abcde");
        let a = parse_answer(b"HTTP/1.0 200 OK\r\n\r\nrest").unwrap();
        assert_eq!(a.body, b"rest");
        assert!(parse_answer(b"garbage").is_err());
        assert!(parse_answer(b"HTTP/1.1 x\r\n\r\n").is_err());
    }

    #[test]
    fn unspecified_bind_is_reached_on_loopback() {
        assert_eq!(
            connect_addr("0.0.0.0".parse().unwrap(), 9).to_string(),
            "127.0.0.1:9"
        );
        assert_eq!(
            connect_addr("::".parse().unwrap(), 9).to_string(),
            "[::1]:9"
        );
        assert_eq!(
            connect_addr("192.0.2.7".parse().unwrap(), 9).to_string(),
            "192.0.2.7:9"
        );
    }
}
