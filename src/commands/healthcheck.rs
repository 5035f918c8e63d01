//! `scenecast healthcheck`: exit 0 if the server at ADDR answers 200 on /readyz (container
//! HEALTHCHECK; no curl needed).

use anyhow::Context;

/// Arguments of `scenecast healthcheck`.
#[derive(clap::Args)]
pub struct Args {
    /// host:port of the server; default 127.0.0.1 and $SCENECAST_PORT (else 8080).
    pub addr: Option<String>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args { addr } = args;
    let port = std::env::var("SCENECAST_PORT").unwrap_or_else(|_| "8080".into());
    healthcheck(&addr.unwrap_or_else(|| format!("127.0.0.1:{port}")))
}

/// A minimal HTTP/1.0 GET of /readyz with a short timeout.
fn healthcheck(addr: &str) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    use std::net::ToSocketAddrs;
    let timeout = std::time::Duration::from_secs(2);
    let sock = addr
        .to_socket_addrs()?
        .next()
        .context("address does not resolve")?;
    let mut stream = std::net::TcpStream::connect_timeout(&sock, timeout)?;
    stream.set_read_timeout(Some(timeout))?;
    write!(stream, "GET /readyz HTTP/1.0\r\nHost: {addr}\r\n\r\n")?;
    let mut head = [0u8; 12];
    stream.read_exact(&mut head)?;
    anyhow::ensure!(
        head.starts_with(b"HTTP/1.") && &head[9..12] == b"200",
        "not ready: {}",
        String::from_utf8_lossy(&head)
    );
    Ok(())
}
