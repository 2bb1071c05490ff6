//! A run folder's pages: `viewer.html`, a self-contained WebGL2 splat viewer of the run's
//! `scene.ply` (orbit, pan, zoom, the dataset's cameras as frusta), and `report.html`, the
//! report with the viewer inside.
//!
//! The viewer ([`TEMPLATE`], `src/viewer/viewer.html`) parses the PLY itself and projects and
//! blends every Gaussian as the project's rasterizer does, so a dataset camera seen in the
//! viewer matches the fit's own render of it (`tests/viewer`). The PLY is embedded as base64
//! up to [`EMBED_LIMIT`] bytes, so the page opens from disk with no server; a larger scene is
//! fetched from `./scene.ply`, which browsers allow over HTTP (`examples/serve.rs`).

use crate::camera::Camera;
use crate::scene::Split;
use anyhow::Result;
use base64::Engine;
use std::path::Path;

/// The viewer page; `__TITLE__`, `__PLY_BASE64__` and `__CAMERAS_JSON__` are filled in.
pub const TEMPLATE: &str = include_str!("viewer.html");

/// Largest PLY embedded in `viewer.html` (bytes). Base64 adds a third, and browsers decode a
/// page of this size in about a second; larger scenes are read from `scene.ply` instead.
pub const EMBED_LIMIT: usize = 48 << 20;

/// One dataset camera shown in the viewer (and selectable by name: `viewer.html#camera=NAME`).
pub struct ViewerCamera<'a> {
    /// The view's name.
    pub name: &'a str,
    /// Train or test (frusta drawn orange and blue).
    pub split: Split,
    /// The camera at the resolution it was fitted at.
    pub camera: &'a Camera,
}

/// The cameras as the page's JSON: `{"cameras": [{name, split, width, height, fx, fy, cx, cy,
/// rotation (world-to-camera, row-major 3×3), translation}]}`.
fn cameras_json(cameras: &[ViewerCamera]) -> String {
    let list: Vec<serde_json::Value> = cameras
        .iter()
        .map(|v| {
            let c = v.camera;
            serde_json::json!({
                "name": v.name,
                "split": match v.split { Split::Train => "train", Split::Test => "test" },
                "width": c.width,
                "height": c.height,
                "fx": c.fx,
                "fy": c.fy,
                "cx": c.cx,
                "cy": c.cy,
                "rotation": c.rotation.transpose().to_cols_array(),
                "translation": c.translation.to_array(),
            })
        })
        .collect();
    // `</` never appears inside the page's <script> element.
    serde_json::json!({ "cameras": list })
        .to_string()
        .replace("</", "<\\/")
}

/// HTML-escapes `text` for the page title.
fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The viewer page for a scene whose PLY file is `ply` (embedded when at most [`EMBED_LIMIT`]
/// bytes) and `cameras`, titled `title`.
pub fn viewer_page(ply: &[u8], cameras: &[ViewerCamera], title: &str) -> String {
    let embedded = if ply.len() <= EMBED_LIMIT {
        base64::engine::general_purpose::STANDARD.encode(ply)
    } else {
        String::new()
    };
    TEMPLATE
        .replace("__TITLE__", &escape(title))
        .replace("__CAMERAS_JSON__", &cameras_json(cameras))
        .replace("__PLY_BASE64__", &embedded)
}

/// Writes `viewer.html` into the run folder `dir` (atomically).
pub fn write_viewer(dir: &Path, ply: &[u8], cameras: &[ViewerCamera], title: &str) -> Result<()> {
    crate::image_io::write_atomic(
        &dir.join("viewer.html"),
        viewer_page(ply, cameras, title).as_bytes(),
    )
}

/// Writes `report.html` into `dir`: `report.md` rendered to HTML (same pictures, same tables)
/// with `viewer.html` embedded at the top.
pub fn write_report_html(dir: &Path, markdown: &str) -> Result<()> {
    let mut body = String::new();
    let options = pulldown_cmark::Options::ENABLE_TABLES;
    pulldown_cmark::html::push_html(
        &mut body,
        pulldown_cmark::Parser::new_ext(markdown, options),
    );
    let page = format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>Fit report</title>\n\
         <style>body{{font:15px/1.5 system-ui,sans-serif;max-width:70em;margin:1em auto;padding:0 1em}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 8px}}\
         img{{max-width:100%}}iframe{{width:100%;height:36em;border:1px solid #ccc}}</style></head>\n\
         <body>\n<h2>The scene</h2>\n<iframe src=\"viewer.html\" title=\"scene viewer\"></iframe>\n\
         <p><a href=\"viewer.html\">Open the viewer alone</a> (drag to orbit, wheel to zoom).</p>\n\
         {body}</body></html>\n"
    );
    crate::image_io::write_atomic(&dir.join("report.html"), page.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_embeds_the_scene_and_cameras_and_no_placeholder_is_left() {
        let camera = Camera {
            width: 4,
            height: 3,
            fx: 2.0,
            fy: 2.0,
            cx: 2.0,
            cy: 1.5,
            rotation: glam::Mat3::IDENTITY,
            translation: glam::Vec3::new(0.0, 0.0, 3.0),
        };
        let cams = [ViewerCamera {
            name: "a</script>",
            split: Split::Test,
            camera: &camera,
        }];
        let page = viewer_page(b"ply bytes", &cams, "x <y>");
        assert!(!page.contains("__"), "a placeholder is left");
        assert!(page.contains(&base64::engine::general_purpose::STANDARD.encode(b"ply bytes")));
        assert!(page.contains("x &lt;y&gt;"));
        assert!(page.contains(r#""name":"a<\/script>""#));
        let big = vec![0u8; EMBED_LIMIT + 1];
        assert!(
            viewer_page(&big, &cams, "t")
                .contains("<script id=\"scene-ply\" type=\"application/octet-stream\"></script>")
        );
    }
}
