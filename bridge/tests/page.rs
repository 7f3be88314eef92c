//! The page over HTTP as a browser meets it: the compressed copies that the page's build writes
//! beside each file (`web/build.mjs`) go to a browser that accepts them and only while they
//! are not older than the file, every page file says `Cache-Control: no-cache` with a
//! `Last-Modified` that a second request revalidates to a 304, and the copies are no way around
//! the manifest.

#![allow(clippy::unwrap_used)]

mod common;

use std::time::{Duration, SystemTime};

use common::{TestBridge, http_request as get};

const SOURCE: &str = "export const answer = 42;\n";
const BROTLI: &[u8] = b"\x0b\x0cbrotli bytes";
const GZIP: &[u8] = b"\x1f\x8bgzip bytes";

/// A page directory: index.html and src/main.js listed, main.js with a brotli and a gzip copy
/// beside it, package.json (not listed) with a gzip copy too.
fn page() -> tempfile::TempDir {
    let web = tempfile::tempdir().unwrap();
    let dir = web.path();
    std::fs::create_dir_all(dir.join("src")).unwrap();
    std::fs::write(dir.join("index.html"), "<!doctype html><title>page</title>").unwrap();
    std::fs::write(dir.join("src/main.js"), SOURCE).unwrap();
    std::fs::write(dir.join("src/main.js.br"), BROTLI).unwrap();
    std::fs::write(dir.join("src/main.js.gz"), GZIP).unwrap();
    std::fs::write(dir.join("package.json"), "{}").unwrap();
    std::fs::write(dir.join("package.json.gz"), GZIP).unwrap();
    std::fs::write(
        dir.join("manifest.json"),
        r#"{"files": ["index.html", "src/main.js"]}"#,
    )
    .unwrap();
    web
}

#[tokio::test]
async fn page_files_come_compressed_when_the_browser_accepts_it() {
    let web = page();
    let dir = web.path().to_owned();
    let bridge = TestBridge::start_with(move |c| c.web_dir = Some(dir)).await;
    let addr = bridge.bridge.local_addr();

    // What Chromium sends: brotli first.
    let br = get(
        addr,
        "/src/main.js",
        &[("Accept-Encoding", "gzip, deflate, br, zstd")],
    )
    .await;
    assert_eq!(br.status, 200);
    assert_eq!(br.header("content-encoding"), Some("br"));
    assert_eq!(br.body, BROTLI);
    assert!(
        br.header("content-type")
            .is_some_and(|t| t.starts_with("text/javascript")),
        "the file's type, not the copy's: {:?}",
        br.header("content-type")
    );
    assert_eq!(br.header("vary"), Some("accept-encoding"));
    assert_eq!(br.header("cache-control"), Some("no-cache"));
    assert!(br.header("last-modified").is_some());
    assert_eq!(br.header("x-cdcr-bridge"), Some("1"));

    // gzip where brotli is not accepted, or refused by its weight.
    for accept in ["gzip", "br;q=0, gzip"] {
        let gz = get(addr, "/src/main.js", &[("Accept-Encoding", accept)]).await;
        assert_eq!(gz.header("content-encoding"), Some("gzip"), "{accept}");
        assert_eq!(gz.body, GZIP, "{accept}");
    }

    // The file as it is to a client that asks for no encoding, and for a file without copies.
    let plain = get(addr, "/src/main.js", &[]).await;
    assert_eq!(plain.header("content-encoding"), None);
    assert_eq!(plain.body, SOURCE.as_bytes());
    let index = get(addr, "/", &[("Accept-Encoding", "br, gzip")]).await;
    assert_eq!(index.status, 200);
    assert_eq!(index.header("content-encoding"), None);
    assert_eq!(index.header("cache-control"), Some("no-cache"));

    // A second request that brings the Last-Modified back is a 304 without a body.
    let again = get(
        addr,
        "/src/main.js",
        &[
            ("Accept-Encoding", "gzip, deflate, br, zstd"),
            ("If-Modified-Since", br.header("last-modified").unwrap()),
        ],
    )
    .await;
    assert_eq!(again.status, 304);
    assert!(again.body.is_empty());

    // The copies are not a way around the manifest.
    for path in [
        "/src/main.js.br",
        "/src/main.js.gz",
        "/package.json.gz",
        "/package.json",
    ] {
        let reply = get(addr, path, &[("Accept-Encoding", "br, gzip")]).await;
        assert_eq!(reply.status, 404, "{path}");
    }
    bridge.bridge.shutdown().await;
}

#[tokio::test]
async fn a_copy_older_than_its_file_is_not_served() {
    let web = page();
    // The source edited after the build: its copies are an hour older.
    let an_hour_ago = SystemTime::now() - Duration::from_secs(3600);
    for copy in ["src/main.js.br", "src/main.js.gz"] {
        std::fs::File::options()
            .write(true)
            .open(web.path().join(copy))
            .unwrap()
            .set_modified(an_hour_ago)
            .unwrap();
    }
    let dir = web.path().to_owned();
    let bridge = TestBridge::start_with(move |c| c.web_dir = Some(dir)).await;
    let reply = get(
        bridge.bridge.local_addr(),
        "/src/main.js",
        &[("Accept-Encoding", "gzip, deflate, br, zstd")],
    )
    .await;
    assert_eq!(reply.status, 200);
    assert_eq!(reply.header("content-encoding"), None);
    assert_eq!(reply.body, SOURCE.as_bytes());
    bridge.bridge.shutdown().await;
}
