//! A minimal HTTP/1.1 client for the tests of the service's HTTP listener.

use std::net::SocketAddr;

/// One HTTP/1.1 GET over `s` (plain or TLS), with a bearer token when given: (status,
/// head, body).
pub async fn http_get_on<S>(mut s: S, path: &str, token: Option<&str>) -> (u16, String, Vec<u8>)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let auth = token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\n{auth}Connection: close\r\n\r\n").as_bytes()).await.unwrap();
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw).await;
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").unwrap_or(raw.len());
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let status = head.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, head, raw.get(split + 4..).unwrap_or_default().to_vec())
}

/// One plain HTTP/1.1 GET to `addr`; status 0 when no HTTP answer came.
#[allow(dead_code)]
pub async fn http_get(addr: SocketAddr, path: &str, token: Option<&str>) -> (u16, String, Vec<u8>) {
    http_get_on(tokio::net::TcpStream::connect(addr).await.unwrap(), path, token).await
}
