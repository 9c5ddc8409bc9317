//! Access control against the real binary: TLS with certificates made here (rcgen), mutual TLS,
//! bearer tokens on every RPC but health, and a token-protected /metrics.

mod common;

use common::Server;
use lps::wire::proto::{self, steering_client::SteeringClient};
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

const TOKEN: &str = "robot-7f3a9c1e5b2d4f60";

/// PEM files of one test PKI: a server CA and the server's certificate (localhost), a client CA
/// and one client's certificate, and a rogue CA nobody trusts.
struct Pki {
    server_ca: PathBuf,
    server_cert: PathBuf,
    server_key: PathBuf,
    client_ca: PathBuf,
    client_cert: PathBuf,
    client_key: PathBuf,
    rogue_ca: PathBuf,
}

fn ca(name: &str) -> CertifiedIssuer<'static, KeyPair> {
    let mut params = CertificateParams::new(Vec::<String>::new()).expect("params");
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name.push(DnType::CommonName, name);
    CertifiedIssuer::self_signed(params, KeyPair::generate().expect("key")).expect("CA")
}

fn leaf(
    names: &[&str],
    issuer: &CertifiedIssuer<'static, KeyPair>,
    dir: &Path,
    stem: &str,
) -> (PathBuf, PathBuf) {
    let params = CertificateParams::new(names.iter().map(|n| n.to_string()).collect::<Vec<_>>())
        .expect("params");
    let key = KeyPair::generate().expect("key");
    let cert = params.signed_by(&key, issuer).expect("sign");
    let (cert_path, key_path) = (
        dir.join(format!("{stem}.pem")),
        dir.join(format!("{stem}.key")),
    );
    std::fs::write(&cert_path, cert.pem()).expect("write cert");
    std::fs::write(&key_path, key.serialize_pem()).expect("write key");
    (cert_path, key_path)
}

fn pki(dir: &Path) -> Pki {
    let (server_issuer, client_issuer, rogue) = (
        ca("lps test server CA"),
        ca("lps test client CA"),
        ca("rogue CA"),
    );
    let write = |name: &str, issuer: &CertifiedIssuer<'static, KeyPair>| {
        let path = dir.join(name);
        std::fs::write(&path, issuer.pem()).expect("write CA");
        path
    };
    let (server_cert, server_key) =
        leaf(&["localhost", "127.0.0.1"], &server_issuer, dir, "server");
    let (client_cert, client_key) = leaf(&["robot-1"], &client_issuer, dir, "client");
    Pki {
        server_ca: write("server-ca.pem", &server_issuer),
        server_cert,
        server_key,
        client_ca: write("client-ca.pem", &client_issuer),
        client_cert,
        client_key,
        rogue_ca: write("rogue-ca.pem", &rogue),
    }
}

fn https(server: &Server) -> String {
    server.grpc.replace("http://127.0.0.1", "https://localhost")
}

async fn tls_channel(
    server: &Server,
    ca: &Path,
    client: Option<(&Path, &Path)>,
) -> Result<Channel, tonic::transport::Error> {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(std::fs::read(ca).expect("ca")))
        .domain_name("localhost");
    if let Some((cert, key)) = client {
        tls = tls.identity(Identity::from_pem(
            std::fs::read(cert).expect("cert"),
            std::fs::read(key).expect("key"),
        ));
    }
    Channel::from_shared(https(server))
        .expect("uri")
        .tls_config(tls)?
        .timeout(Duration::from_secs(10))
        .connect()
        .await
}

fn steer_request(token: Option<&str>) -> tonic::Request<proto::SteerRequest> {
    let (plans, _) = common::plans(1, 8, 16);
    let mut request = tonic::Request::new(proto::SteerRequest {
        work_fraction: 0.0,
        compute_budget_ms: 0.0,
        observation: Some(common::observation(1, 32)),
        plans: Some(plans),
    });
    if let Some(token) = token {
        request.metadata_mut().insert(
            "authorization",
            format!("Bearer {token}").parse().expect("header"),
        );
    }
    request
}

async fn health(channel: Channel) -> i32 {
    let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
    let started = std::time::Instant::now();
    loop {
        let status = client
            .check(tonic_health::pb::HealthCheckRequest {
                service: "lps.v1.Steering".into(),
            })
            .await
            .expect("health needs no token")
            .into_inner()
            .status;
        if status == tonic_health::pb::health_check_response::ServingStatus::Serving as i32
            || started.elapsed() > Duration::from_secs(60)
        {
            return status;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_and_tokens_guard_every_rpc_but_health() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pki = pki(dir.path());
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, format!("# one per robot\n{TOKEN}\n")).expect("tokens");
    let arg = |p: &Path| p.to_str().expect("utf-8").to_string();
    let (cert, key, client_ca, token_file) = (
        arg(&pki.server_cert),
        arg(&pki.server_key),
        arg(&pki.client_ca),
        arg(&tokens),
    );
    let server = Server::start(&[
        "--tls-cert",
        &cert,
        "--tls-key",
        &key,
        "--tls-client-ca",
        &client_ca,
        "--token-file",
        &token_file,
        "--metrics-require-token",
    ]);
    assert!(
        !server.log().contains(TOKEN),
        "the token must never be logged"
    );

    // The right CA and a client certificate: health without a token, Steer with one.
    let channel = tls_channel(
        &server,
        &pki.server_ca,
        Some((&pki.client_cert, &pki.client_key)),
    )
    .await
    .expect("mutual TLS handshake");
    assert_eq!(
        health(channel.clone()).await,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    let mut client = SteeringClient::new(channel);
    let reply = client
        .steer(steer_request(Some(TOKEN)))
        .await
        .expect("an accepted token steers")
        .into_inner();
    assert_eq!(reply.scores.len(), 8);

    // No token, a wrong token, a malformed header: UNAUTHENTICATED, for reflection-free RPCs too.
    for token in [None, Some("robot-0000000000000000")] {
        let status = client
            .steer(steer_request(token))
            .await
            .expect_err("refused");
        assert_eq!(status.code(), tonic::Code::Unauthenticated, "{status:?}");
        assert!(!status.message().contains(TOKEN));
    }
    let mut info = tonic::Request::new(proto::GetModelInfoRequest {});
    info.metadata_mut()
        .insert("authorization", TOKEN.parse().expect("header"));
    assert_eq!(
        client
            .get_model_info(info)
            .await
            .expect_err("no Bearer prefix")
            .code(),
        tonic::Code::Unauthenticated
    );

    // A client that trusts another CA refuses the server; a client without a certificate is
    // refused by the server (mutual TLS).
    let rogue = tls_channel(
        &server,
        &pki.rogue_ca,
        Some((&pki.client_cert, &pki.client_key)),
    )
    .await;
    let rogue_failed = match rogue {
        Err(_) => true,
        Ok(channel) => tonic_health::pb::health_client::HealthClient::new(channel)
            .check(tonic_health::pb::HealthCheckRequest::default())
            .await
            .is_err(),
    };
    assert!(
        rogue_failed,
        "a server certificate from an untrusted CA must be refused"
    );
    let anonymous = match tls_channel(&server, &pki.server_ca, None).await {
        Err(_) => true,
        Ok(channel) => tonic_health::pb::health_client::HealthClient::new(channel)
            .check(tonic_health::pb::HealthCheckRequest::default())
            .await
            .is_err(),
    };
    assert!(
        anonymous,
        "without a client certificate the handshake must fail"
    );
    // Plaintext to a TLS port fails too.
    let plaintext = Channel::from_shared(server.grpc.clone())
        .expect("uri")
        .timeout(Duration::from_secs(5))
        .connect()
        .await;
    if let Ok(channel) = plaintext {
        assert!(
            tonic_health::pb::health_client::HealthClient::new(channel)
                .check(tonic_health::pb::HealthCheckRequest::default())
                .await
                .is_err()
        );
    }

    // /metrics needs the token too (401 without), and counts the refusals.
    let scrape = |authorization: Option<&str>| {
        use std::io::{Read, Write};
        let mut stream = std::net::TcpStream::connect(&server.metrics).expect("connect metrics");
        let header = authorization
            .map(|t| format!("Authorization: Bearer {t}\r\n"))
            .unwrap_or_default();
        write!(
            stream,
            "GET /metrics HTTP/1.1\r\nHost: x\r\n{header}Connection: close\r\n\r\n"
        )
        .expect("send");
        let mut text = String::new();
        stream.read_to_string(&mut text).expect("read");
        text
    };
    assert!(scrape(None).starts_with("HTTP/1.1 401"));
    assert!(scrape(Some("wrong-token-0000000000")).starts_with("HTTP/1.1 401"));
    let text = scrape(Some(TOKEN));
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    let refused: f64 = text
        .lines()
        .find(|l| l.starts_with("lps_unauthenticated_total"))
        .and_then(|l| l.split_whitespace().last())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    assert!(refused >= 3.0, "three refusals counted, got {refused}");
}

#[test]
fn bad_security_flags_stop_the_server_with_a_named_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bundle = dir.path().join("bundle");
    common::init_bundle(&bundle, "tiny");
    let not_pem = dir.path().join("cert.pem");
    std::fs::write(&not_pem, "garbage").expect("write");
    let empty_tokens = dir.path().join("tokens");
    std::fs::write(&empty_tokens, "# none yet\n").expect("write");
    let serve = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_lps"))
            .args([
                "serve",
                "--model",
                bundle.to_str().expect("utf-8"),
                "--addr",
                "127.0.0.1:0",
                "--metrics-addr",
                "127.0.0.1:0",
            ])
            .args(extra)
            .output()
            .expect("run");
        assert!(!out.status.success(), "{extra:?} must be refused");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let p = |p: &Path| p.to_str().expect("utf-8").to_string();
    assert!(serve(&["--tls-cert", &p(&not_pem), "--tls-key", &p(&not_pem)]).contains("not PEM"));
    assert!(serve(&["--token-file", &p(&empty_tokens)]).contains("holds no token"));
    assert!(serve(&["--metrics-require-token"]).contains("needs tokens"));
    let absent = serve(&["--token-file", &p(&dir.path().join("absent"))]);
    assert!(
        absent.contains("the token file") && absent.contains("absent: cannot read"),
        "{absent}"
    );
}
