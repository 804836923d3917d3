//! The [`Document`] as one self-contained HTML page: inline CSS, the figures as PNG
//! data URIs, no scripts and no external references.

use super::{Block, Document, Figure, Section, Table};
use base64::Engine as _;
use std::fmt::Write as _;

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:1em 0;font-size:13px}th,td{border:1px solid #ccc;padding:3px 6px;text-align:right}\
td:first-child,th:first-child{text-align:left}th{background:#f3f3f3}td.paper{background:#fff8e6}\
.side-by-side{display:flex;flex-wrap:wrap;gap:1em}.side{flex:0 0 680px}code{background:#f3f3f3;padding:0 3px}\
figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #ddd}figcaption{font-size:13px;color:#444;max-width:1000px}";

/// Text escaped for HTML content and attribute values.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The document as an HTML page.
pub fn render(doc: &Document) -> String {
    let mut s = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
        escape(&doc.title),
        escape(&doc.title)
    );
    for b in &doc.intro {
        block(b, &mut s);
    }
    for sec in &doc.sections {
        section(sec, 2, &mut s);
    }
    s.push_str("</body></html>\n");
    s
}

fn section(sec: &Section, level: usize, s: &mut String) {
    let h = level.min(6);
    let _ = writeln!(s, "<h{h}>{}</h{h}>", escape(&sec.title));
    for b in &sec.blocks {
        block(b, s);
    }
    if sec.side_by_side && !sec.subsections.is_empty() {
        s.push_str("<div class=\"side-by-side\">\n");
        for sub in &sec.subsections {
            s.push_str("<div class=\"side\">\n");
            section(sub, level + 1, s);
            s.push_str("</div>\n");
        }
        s.push_str("</div>\n");
    } else {
        for sub in &sec.subsections {
            section(sub, level + 1, s);
        }
    }
}

fn table(t: &Table, s: &mut String) {
    s.push_str("<table><tr>");
    for c in &t.columns {
        let _ = write!(s, "<th>{}</th>", escape(&c.header));
    }
    s.push_str("</tr>\n");
    for row in &t.rows {
        s.push_str("<tr>");
        for (i, c) in row.iter().enumerate() {
            let quoted = t.columns.get(i).is_some_and(|col| col.quoted);
            let text = escape(&c.text);
            let _ = write!(
                s,
                "<td{}>{}</td>",
                if quoted { " class=\"paper\"" } else { "" },
                if c.code {
                    format!("<code>{text}</code>")
                } else {
                    text
                }
            );
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</table>\n");
}

/// A figure with its PNG as a base64 data URI, so the page stays one file.
fn figure(f: &Figure, s: &mut String) {
    match &f.png {
        Ok(png) => {
            let _ = writeln!(
                s,
                "<figure><img alt=\"{}\" width=\"{}\" height=\"{}\" src=\"data:image/png;base64,{}\"><figcaption>{}</figcaption></figure>",
                escape(&f.title),
                f.size.0,
                f.size.1,
                base64::engine::general_purpose::STANDARD.encode(png),
                escape(&f.caption)
            );
        }
        Err(why) => {
            let _ = writeln!(
                s,
                "<p><em>{} ({}): not drawn: {}</em></p>",
                escape(&f.title),
                escape(&f.file),
                escape(why)
            );
        }
    }
}

fn block(b: &Block, s: &mut String) {
    match b {
        Block::Paragraph(t) => {
            let _ = writeln!(s, "<p>{}</p>", escape(t));
        }
        Block::Note(t) => {
            let _ = writeln!(s, "<p class=\"note\"><em>{}</em></p>", escape(t));
        }
        Block::List(items) => {
            s.push_str("<ul>");
            for i in items {
                let _ = write!(s, "<li>{}</li>", escape(i));
            }
            s.push_str("</ul>\n");
        }
        Block::Table(t) => table(t, s),
        Block::Figure(f) => figure(f, s),
        Block::Preformatted(t) => {
            let _ = writeln!(s, "<pre>{}</pre>", escape(t));
        }
    }
}
