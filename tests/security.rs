//! TLS, mutual TLS and bearer-token roles, end to end over loopback. Certificates are made
//! in the test (rcgen), never committed.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use grindvis_service::config::ServiceConfig;
use grindvis_service::proto;
use grindvis_service::proto::vision_service_client::VisionServiceClient;
use grindvis_service::{serve, State};
use rcgen::{BasicConstraints, Certificate, CertificateParams, IsCa, KeyPair};
use tonic::transport::{Channel, ClientTlsConfig, Identity};
use tonic::Code;

mod http;

struct Ca {
    cert: Certificate,
    key: KeyPair,
}

fn ca() -> Ca {
    let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let key = KeyPair::generate().unwrap();
    let cert = p.self_signed(&key).unwrap();
    Ca { cert, key }
}

/// A leaf certificate for `names`, signed by `ca`: (cert PEM, key PEM).
fn leaf(ca: &Ca, names: &[&str]) -> (String, String) {
    let p = CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
    let key = KeyPair::generate().unwrap();
    let cert = p.signed_by(&key, &ca.cert, &ca.key).unwrap();
    (cert.pem(), key.serialize_pem())
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Mutual TLS with `ca` and the server's `(cert, key)`, and the `tokens` file, in `dir`.
fn secured(dir: &Path, ca: &Ca, server: &(String, String), tokens: &str) -> ServiceConfig {
    ServiceConfig {
        data_dir: dir.join("data"),
        metrics_listen: None,
        compute_threads: 2,
        tls_cert: Some(write(dir, "server.pem", &server.0)),
        tls_key: Some(write(dir, "server.key", &server.1)),
        tls_client_ca: Some(write(dir, "ca.pem", &ca.cert.pem())),
        tokens_file: Some(write(dir, "tokens.toml", tokens)),
        ..ServiceConfig::default()
    }
}

const OPERATOR: &str = "operator-token-0123456789";
const ADMIN: &str = "admin-token-abcdefghijklmn";

async fn client(addr: std::net::SocketAddr, ca: &Ca, identity: Option<&(String, String)>) -> Result<Channel, String> {
    let mut tls = ClientTlsConfig::new()
        .domain_name("localhost")
        .ca_certificate(tonic::transport::Certificate::from_pem(ca.cert.pem()));
    if let Some((c, k)) = identity {
        tls = tls.identity(Identity::from_pem(c, k));
    }
    let ep = Channel::from_shared(format!("https://{addr}")).unwrap().tls_config(tls).map_err(|e| e.to_string())?;
    ep.connect_timeout(Duration::from_secs(5)).connect().await.map_err(|e| format!("{e:?}"))
}

fn with_token<T>(m: T, token: Option<&str>) -> tonic::Request<T> {
    let mut r = tonic::Request::new(m);
    if let Some(t) = token {
        r.metadata_mut().insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    r
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mtls_and_roles() {
    let dir = std::env::temp_dir().join(format!("grindvis-security-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let good_ca = ca();
    let (server_cert, server_key) = leaf(&good_ca, &["localhost"]);
    let client_id = leaf(&good_ca, &["cell-3-plc"]);
    let rogue_ca = ca();
    let rogue_id = leaf(&rogue_ca, &["intruder"]);
    let tokens = format!(
        "[[token]]\nname = \"plc\"\nrole = \"operator\"\ntoken = \"{OPERATOR}\"\n\
         [[token]]\nname = \"engineer\"\nrole = \"admin\"\ntoken = \"{ADMIN}\"\n"
    );
    let (state, _) = State::open(secured(&dir, &good_ca, &(server_cert, server_key), &tokens)).unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(Arc::new(state), listener, async {
        let _ = rx.await;
    }));

    // The right client certificate: roles decide.
    let ch = client(addr, &good_ca, Some(&client_id)).await.expect("mTLS with a good client certificate");
    let mut c = VisionServiceClient::new(ch.clone());
    let e = c.list_workpieces(with_token(proto::ListWorkpiecesRequest {}, None)).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
    let e = c
        .list_workpieces(with_token(proto::ListWorkpiecesRequest {}, Some("not-a-valid-token-at-all")))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    c.list_workpieces(with_token(proto::ListWorkpiecesRequest {}, Some(OPERATOR))).await.expect("operator may list");
    let e = c
        .activate_calibration(with_token(proto::ActivateCalibrationRequest { id: "cal-x".into() }, Some(OPERATOR)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
    assert!(!e.message().contains(OPERATOR), "the token is never echoed");
    // Admin passes the role check and reaches the handler (which finds no such calibration).
    let e = c
        .activate_calibration(with_token(proto::ActivateCalibrationRequest { id: "cal-x".into() }, Some(ADMIN)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    // Health stays open for probes.
    let mut h = tonic_health::pb::health_client::HealthClient::new(ch);
    h.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await.expect("health needs no token");

    // A client certificate from another CA, or none, is refused at the handshake.
    for (name, id) in [("rogue certificate", Some(&rogue_id)), ("no certificate", None)] {
        let refused = match client(addr, &good_ca, id).await {
            Err(_) => true,
            Ok(ch) => VisionServiceClient::new(ch)
                .list_workpieces(with_token(proto::ListWorkpiecesRequest {}, Some(ADMIN)))
                .await
                .is_err(),
        };
        assert!(refused, "{name} must be refused");
    }
    let _ = tx.send(());
    server.await.unwrap().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The HTTP listener (the commissioning page and its API) speaks TLS with the gRPC port's
/// certificate, asks for the client certificate under mutual TLS, and keeps the API behind
/// the tokens; plain HTTP gets no answer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_over_tls_needs_the_client_certificate_and_a_token() {
    use tokio_rustls::rustls;
    use tokio_rustls::rustls::pki_types::pem::PemObject;
    use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
    let dir = std::env::temp_dir().join(format!("grindvis-page-tls-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let good_ca = ca();
    let (server_cert, server_key) = leaf(&good_ca, &["localhost"]);
    let client_id = leaf(&good_ca, &["commissioning-laptop"]);
    let tokens = format!("[[token]]\nname = \"page\"\nrole = \"operator\"\ntoken = \"{OPERATOR}\"\n");
    let (state, _) = State::open(secured(&dir, &good_ca, &(server_cert, server_key), &tokens)).unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(grindvis_service::page::serve_http(Arc::new(state), listener, async {
        let _ = rx.await;
    }));

    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut roots = rustls::RootCertStore::empty();
    roots.add(CertificateDer::from(good_ca.cert.der().to_vec())).unwrap();
    let builder = || {
        rustls::ClientConfig::builder_with_provider(Arc::clone(&provider))
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots.clone())
    };
    let chain = vec![CertificateDer::from_pem_slice(client_id.0.as_bytes()).unwrap()];
    let key = PrivateKeyDer::from_pem_slice(client_id.1.as_bytes()).unwrap();
    let with_cert = Arc::new(builder().with_client_auth_cert(chain, key).unwrap());
    let without_cert = Arc::new(builder().with_no_client_auth());
    let get = |cfg: Arc<rustls::ClientConfig>, path: &'static str, token: Option<&'static str>| async move {
        let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
        let name = ServerName::try_from("localhost").unwrap();
        match tokio_rustls::TlsConnector::from(cfg).connect(name, tcp).await {
            Ok(tls) => http::http_get_on(tls, path, token).await,
            Err(e) => (0, e.to_string(), Vec::new()),
        }
    };

    let (status, _, body) = get(Arc::clone(&with_cert), "/api/state", Some(OPERATOR)).await;
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let s: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!((s["tls"].as_bool(), s["auth"].as_bool()), (Some(true), Some(true)));
    assert_eq!(get(Arc::clone(&with_cert), "/api/detects", None).await.0, 401, "no token, no data");
    assert_eq!(get(Arc::clone(&with_cert), "/", None).await.0, 200, "the page itself is open");
    let (status, why, _) = get(without_cert, "/api/state", Some(OPERATOR)).await;
    assert_ne!(status, 200, "no client certificate must be refused ({why})");
    let (status, head, _) = http::http_get(addr, "/api/state", Some(OPERATOR)).await;
    assert_eq!(status, 0, "plain HTTP on the TLS listener gets no HTTP answer: {head}");
    let _ = tx.send(());
    server.await.unwrap().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}
