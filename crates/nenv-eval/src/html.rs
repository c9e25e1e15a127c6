//! `index.html`: one self-contained page (every picture embedded as a `data:` PNG, no external
//! file, script or font): the report's tables, and per map the renders with their FLIP error
//! maps, the reconstructions and the densities side by side, and the plots.

use crate::markdown::document;
use crate::plot::file_stem;
use crate::report::Report;
use crate::row::Artifacts;
use base64::Engine as _;
use std::fmt::Write as _;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Inline Markdown of our own tables: `code`, **bold**, escaped text.
fn inline(s: &str) -> String {
    let e = esc(s).replace("\\|", "|");
    let mut out = String::new();
    let mut code = false;
    for (i, part) in e.split('`').enumerate() {
        if i > 0 {
            out.push_str(if code { "</code>" } else { "<code>" });
            code = !code;
        }
        out.push_str(part);
    }
    let mut res = String::new();
    let mut bold = false;
    for (i, part) in out.split("**").enumerate() {
        if i > 0 {
            res.push_str(if bold { "</b>" } else { "<b>" });
            bold = !bold;
        }
        res.push_str(part);
    }
    res
}

fn split_row(line: &str) -> Vec<String> {
    let t = line.trim().trim_start_matches('|').trim_end_matches('|');
    // Split on `|` not preceded by a backslash.
    let mut cells = Vec::new();
    let mut cur = String::new();
    let mut prev = ' ';
    for c in t.chars() {
        if c == '|' && prev != '\\' {
            cells.push(cur.trim().to_string());
            cur.clear();
        } else {
            cur.push(c);
        }
        prev = c;
    }
    cells.push(cur.trim().to_string());
    cells
}

/// The subset of Markdown the report writes (headings, tables, lists, paragraphs) as HTML.
pub fn markdown(md: &str) -> String {
    let mut out = String::new();
    let lines: Vec<&str> = md.lines().collect();
    let mut i = 0;
    let mut in_list = false;
    while i < lines.len() {
        let l = lines[i];
        if !l.starts_with("- ") && in_list {
            out.push_str("</ul>\n");
            in_list = false;
        }
        if let Some(h) = l.strip_prefix("## ") {
            let _ = writeln!(out, "<h2>{}</h2>", inline(h));
        } else if let Some(h) = l.strip_prefix("# ") {
            let _ = writeln!(out, "<h1>{}</h1>", inline(h));
        } else if l.starts_with('|') {
            out.push_str("<table>\n");
            let head = split_row(l);
            out.push_str("<tr>");
            for c in &head {
                let _ = write!(out, "<th>{}</th>", inline(c));
            }
            out.push_str("</tr>\n");
            i += 1;
            if lines.get(i).is_some_and(|x| x.starts_with("|-")) {
                i += 1;
            }
            while i < lines.len() && lines[i].starts_with('|') {
                out.push_str("<tr>");
                for c in split_row(lines[i]) {
                    let _ = write!(out, "<td>{}</td>", inline(&c));
                }
                out.push_str("</tr>\n");
                i += 1;
            }
            out.push_str("</table>\n");
            continue;
        } else if let Some(item) = l.strip_prefix("- ") {
            if !in_list {
                out.push_str("<ul>\n");
                in_list = true;
            }
            let _ = writeln!(out, "<li>{}</li>", inline(item));
        } else if !l.trim().is_empty() {
            let _ = writeln!(out, "<p>{}</p>", inline(l.trim_end_matches("  ")));
        }
        i += 1;
    }
    if in_list {
        out.push_str("</ul>\n");
    }
    out
}

fn img(png: &[u8], alt: &str) -> String {
    format!(
        "<img alt=\"{}\" src=\"data:image/png;base64,{}\">",
        esc(alt),
        base64::engine::general_purpose::STANDARD.encode(png)
    )
}

fn figure(png: Option<&Vec<u8>>, caption: &str) -> String {
    match png {
        Some(p) => format!(
            "<figure>{}<figcaption>{}</figcaption></figure>\n",
            img(p, caption),
            esc(caption)
        ),
        None => String::new(),
    }
}

fn pictures(a: &Artifacts) -> String {
    let mut s = String::new();
    if a.reference_render_png.is_some() || a.methods.iter().any(|m| m.render_png.is_some()) {
        let _ = writeln!(
            s,
            "<h3>Renders (equal spp) and FLIP error against the reference</h3><div class=\"grid\">"
        );
        s.push_str(&figure(
            a.reference_render_png.as_ref(),
            &format!("{}: reference (pc)", a.map),
        ));
        for m in &a.methods {
            s.push_str(&figure(
                m.render_png.as_ref(),
                &format!("{}: {}", a.map, m.method),
            ));
            s.push_str(&figure(
                m.flip_png.as_ref(),
                &format!("{}: {} FLIP", a.map, m.method),
            ));
        }
        s.push_str("</div>\n");
    }
    let _ = writeln!(
        s,
        "<h3>Reconstructions (tone-mapped)</h3><div class=\"grid\">"
    );
    s.push_str(&figure(a.recon_png.as_ref(), &format!("{}: map", a.map)));
    for m in &a.methods {
        s.push_str(&figure(
            m.recon_png.as_ref(),
            &format!("{}: {} radiance", a.map, m.method),
        ));
    }
    s.push_str("</div>\n");
    let _ = writeln!(
        s,
        "<h3>Densities (grey log scale from the exact density's 1st percentile to its peak)</h3><div class=\"grid\">"
    );
    s.push_str(&figure(
        a.reference_pdf_png.as_ref(),
        &format!("{}: exact density", a.map),
    ));
    for m in &a.methods {
        s.push_str(&figure(
            m.pdf_png.as_ref(),
            &format!("{}: {} density", a.map, m.method),
        ));
    }
    s.push_str("</div>\n");
    s
}

/// The whole page.
pub fn page(report: &Report, plots: &[(String, Vec<u8>)], command: &str) -> String {
    let md = document(report, command);
    let mut s = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>nenv evaluation</title>\n<style>\nbody{font-family:sans-serif;margin:1.5em;color:#222}\ntable{border-collapse:collapse;font-size:12px;margin:0.5em 0}\ntd,th{border:1px solid #ccc;padding:2px 6px;text-align:right}\ntd:first-child,th:first-child{text-align:left}\n.grid{display:flex;flex-wrap:wrap;gap:8px}\nfigure{margin:0;font-size:11px;text-align:center}\nfigure img{display:block;max-width:360px;image-rendering:pixelated}\n.plots img{max-width:760px}\ncode{background:#f3f3f3}\n</style></head><body>\n",
    );
    // The Markdown report split at its map sections, with each map's pictures after its table.
    let maps = report.maps();
    let mut rest = md.as_str();
    let mut sections: Vec<(Option<String>, String)> = Vec::new();
    for m in &maps {
        let marker = format!("\n## {m}\n");
        if let Some(pos) = rest.find(&marker) {
            let (a, b) = rest.split_at(pos);
            sections.push((None, a.to_string()));
            // This map's section runs to the next "\n## ".
            let body = &b[1..];
            let end = body[3..].find("\n## ").map_or(body.len(), |e| e + 3);
            sections.push((Some(m.clone()), body[..end].to_string()));
            rest = &body[end..];
        }
    }
    sections.push((None, rest.to_string()));
    for (map, text) in sections {
        s.push_str(&markdown(&text));
        if let Some(map) = map {
            let stem = file_stem(&map);
            let mine: Vec<&(String, Vec<u8>)> = plots
                .iter()
                .filter(|(n, _)| n.starts_with(&format!("{stem}_")))
                .collect();
            if !mine.is_empty() {
                s.push_str("<h3>Plots</h3><div class=\"grid plots\">\n");
                for (n, png) in mine {
                    s.push_str(&figure(Some(png), n));
                }
                s.push_str("</div>\n");
            }
            if let Some(a) = report.artifacts.iter().find(|a| a.map == map) {
                s.push_str(&pictures(a));
            }
        }
    }
    s.push_str("</body></html>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_tables_lists_and_code_become_html() {
        let h =
            markdown("## T\n\n| a | b\\|c |\n|---|---:|\n| `x` | **1** |\n\n- one\n- two\ntext");
        assert!(h.contains("<h2>T</h2>"));
        assert!(h.contains("<th>b|c</th>"));
        assert!(h.contains("<td><code>x</code></td><td><b>1</b></td>"));
        assert!(h.contains("<ul>\n<li>one</li>\n<li>two</li>\n</ul>"));
        assert!(h.contains("<p>text</p>"));
        assert!(!markdown("<script>").contains("<script>"));
    }
}
