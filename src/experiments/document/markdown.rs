//! The [`Document`] as GitHub-flavoured Markdown: `#` headings by level, blocks
//! separated by a blank line, pipe tables, figures as relative image links with their
//! caption in italics.

use super::{Block, Document, Figure, Section, Table};

/// The document as Markdown.
pub fn render(doc: &Document) -> String {
    let mut chunks = vec![format!("# {}", doc.title)];
    chunks.extend(doc.intro.iter().map(block));
    for s in &doc.sections {
        section(s, 2, &mut chunks);
    }
    let mut out = chunks.join("\n\n");
    out.push('\n');
    out
}

fn section(s: &Section, level: usize, chunks: &mut Vec<String>) {
    chunks.push(format!("{} {}", "#".repeat(level.min(6)), s.title));
    chunks.extend(s.blocks.iter().map(block));
    for sub in &s.subsections {
        section(sub, level + 1, chunks);
    }
}

/// Text as a table cell: a pipe would end the cell and a line break the row.
pub fn cell(text: &str) -> String {
    text.replace('|', "\\|").replace('\n', " ")
}

fn table(t: &Table) -> String {
    let line = |cells: Vec<String>| format!("| {} |", cells.join(" | "));
    let mut lines = vec![
        line(t.columns.iter().map(|c| cell(&c.header)).collect()),
        format!("|{}", "---|".repeat(t.columns.len())),
    ];
    for row in &t.rows {
        lines.push(line(
            row.iter()
                .map(|c| {
                    if c.code {
                        format!("`{}`", cell(&c.text))
                    } else {
                        cell(&c.text)
                    }
                })
                .collect(),
        ));
    }
    lines.join("\n")
}

fn figure(f: &Figure) -> String {
    match &f.png {
        Ok(_) => format!("![{}]({})\n\n*{}*", f.title, f.file, f.caption),
        Err(why) => format!("*{} ({}): not drawn: {why}*", f.title, f.file),
    }
}

fn block(b: &Block) -> String {
    match b {
        Block::Paragraph(t) => t.clone(),
        Block::Note(t) => format!("*{t}*"),
        Block::List(items) => items
            .iter()
            .map(|i| format!("- {i}"))
            .collect::<Vec<_>>()
            .join("\n"),
        Block::Table(t) => table(t),
        Block::Figure(f) => figure(f),
        Block::Preformatted(t) => {
            let nl = if t.ends_with('\n') { "" } else { "\n" };
            format!("```\n{t}{nl}```")
        }
    }
}
