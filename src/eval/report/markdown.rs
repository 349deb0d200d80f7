//! The report as Markdown.

use super::Block;
use std::fmt::Write as _;

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|")
}

pub fn render_markdown(blocks: &[Block]) -> String {
    let mut s = String::new();
    for block in blocks {
        match block {
            Block::Heading(level, t) => {
                let _ = writeln!(s, "{} {t}\n", "#".repeat(*level));
            }
            Block::Paragraph(t) => {
                let _ = writeln!(s, "{t}\n");
            }
            Block::List(items) => {
                for i in items {
                    let _ = writeln!(s, "- {i}");
                }
                s.push('\n');
            }
            Block::Table(header, rows) => {
                let _ = writeln!(
                    s,
                    "| {} |",
                    header
                        .iter()
                        .map(|h| md_cell(h))
                        .collect::<Vec<_>>()
                        .join(" | ")
                );
                let _ = writeln!(s, "|{}", "---|".repeat(header.len()));
                for r in rows {
                    let cells: Vec<String> = r
                        .iter()
                        .map(|c| {
                            if let Some(inner) = c.strip_prefix("**") {
                                format!("**{}**", md_cell(inner.trim_end_matches("**")))
                            } else {
                                md_cell(c)
                            }
                        })
                        .collect();
                    let _ = writeln!(s, "| {} |", cells.join(" | "));
                }
                s.push('\n');
            }
            Block::Image(caption, path) => {
                let _ = writeln!(s, "![{caption}]({path})\n\n*{caption}*\n");
            }
            Block::Details(summary, text) => {
                let _ = writeln!(
                    s,
                    "<details><summary>{summary}</summary>\n\n```json\n{text}\n```\n\n</details>\n"
                );
            }
        }
    }
    s
}
