//! Serves a run folder over HTTP on this machine only, for browsers that refuse to read a
//! large `scene.ply` from disk next to `viewer.html`:
//!
//! ```text
//! cargo run --release --example serve -- runs/fit        # then open the printed address
//! ```

use anyhow::{Context, Result, bail};
use clap::Parser;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};

#[derive(Parser, Debug)]
#[command(about = "Serve a run folder (viewer.html, scene.ply, report.html) on 127.0.0.1")]
struct Args {
    /// The run folder (fit_scene's --out).
    run: PathBuf,
    /// Port on 127.0.0.1.
    #[arg(long, default_value_t = 8765)]
    port: u16,
}

/// Content type of a file by its extension.
fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("png") => "image/png",
        Some("svg") => "image/svg+xml",
        Some("json") => "application/json",
        Some("md" | "toml" | "txt") => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// The file under `root` a request path names; `None` for paths leaving the folder.
fn resolve(root: &Path, request: &str) -> Option<PathBuf> {
    let path = request.split(['?', '#']).next()?.trim_start_matches('/');
    let path = if path.is_empty() { "viewer.html" } else { path };
    let relative = Path::new(path);
    relative
        .components()
        .all(|c| matches!(c, Component::Normal(_)))
        .then(|| root.join(relative))
}

fn answer(stream: &mut TcpStream, root: &Path) -> Result<()> {
    let mut line = String::new();
    BufReader::new(&*stream).read_line(&mut line)?;
    let mut words = line.split_whitespace();
    let (method, target) = (words.next().unwrap_or(""), words.next().unwrap_or("/"));
    let file = resolve(root, target).filter(|p| p.is_file());
    match (method, file) {
        ("GET", Some(file)) => {
            let body = std::fs::read(&file)?;
            write!(
                stream,
                "HTTP/1.1 200 OK\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                content_type(&file),
                body.len()
            )?;
            stream.write_all(&body)?;
        }
        _ => write!(
            stream,
            "HTTP/1.1 404 Not Found\r\nContent-Length: 9\r\nConnection: close\r\n\r\nnot found"
        )?,
    }
    Ok(())
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !args.run.join("viewer.html").is_file() {
        bail!(
            "{}: no viewer.html here (fit_scene writes one into every run folder it finishes)",
            args.run.display()
        );
    }
    let listener = TcpListener::bind(("127.0.0.1", args.port))
        .with_context(|| format!("listening on 127.0.0.1:{}", args.port))?;
    println!(
        "serving {} at http://127.0.0.1:{}/viewer.html (report: /report.html); Ctrl-C stops",
        args.run.display(),
        args.port
    );
    for stream in listener.incoming() {
        let mut stream = match stream {
            Ok(s) => s,
            Err(e) => {
                eprintln!("connection failed: {e}");
                continue;
            }
        };
        if let Err(e) = answer(&mut stream, &args.run) {
            eprintln!("request failed: {e}");
        }
    }
    Ok(())
}
