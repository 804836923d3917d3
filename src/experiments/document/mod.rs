//! A report as data: a title, sections with paragraphs, notes, lists, tables, figures
//! and preformatted text, built once and laid out by two renderers
//! ([`markdown::render`], [`html::render`]) that add no content of their own. Text is
//! plain (no markup): each renderer escapes it for its format.

pub mod html;
pub mod markdown;

/// A whole document.
#[derive(Debug, Clone, Default)]
pub struct Document {
    /// The title (the one top-level heading).
    pub title: String,
    /// Blocks between the title and the first section.
    pub intro: Vec<Block>,
    /// The sections, in order.
    pub sections: Vec<Section>,
}

/// A section: a heading, its blocks, then its subsections.
#[derive(Debug, Clone, Default)]
pub struct Section {
    /// Heading.
    pub title: String,
    /// Blocks under the heading, before any subsection.
    pub blocks: Vec<Block>,
    /// Subsections (one heading level down).
    pub subsections: Vec<Section>,
    /// Whether the subsections are short enough to sit side by side where the format
    /// allows it (HTML); a layout hint, the content is the same.
    pub side_by_side: bool,
}

impl Section {
    /// A section of `blocks` under `title`, without subsections.
    pub fn new(title: impl Into<String>, blocks: Vec<Block>) -> Self {
        Self {
            title: title.into(),
            blocks,
            ..Self::default()
        }
    }
}

/// One block of content.
#[derive(Debug, Clone)]
pub enum Block {
    /// A paragraph.
    Paragraph(String),
    /// A short remark set apart from the text (italic).
    Note(String),
    /// A bulleted list, one paragraph per item.
    List(Vec<String>),
    /// A table.
    Table(Table),
    /// A figure.
    Figure(Figure),
    /// Monospaced text kept as it is (line breaks and alignment matter).
    Preformatted(String),
}

/// A table: a header row and body rows of as many cells.
#[derive(Debug, Clone, Default)]
pub struct Table {
    /// The columns, in order.
    pub columns: Vec<Column>,
    /// The body rows; each has one cell per column.
    pub rows: Vec<Vec<Cell>>,
}

/// A column of a table.
#[derive(Debug, Clone)]
pub struct Column {
    /// The header.
    pub header: String,
    /// Whether it holds figures quoted from elsewhere (the paper's), shown apart from
    /// the measured ones where the format allows it.
    pub quoted: bool,
}

impl Column {
    /// A column of measured or descriptive values.
    pub fn new(header: impl Into<String>) -> Self {
        Self {
            header: header.into(),
            quoted: false,
        }
    }
    /// A column of quoted figures.
    pub fn quoted(header: impl Into<String>) -> Self {
        Self {
            header: header.into(),
            quoted: true,
        }
    }
}

/// One cell of a table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cell {
    /// The text.
    pub text: String,
    /// Whether the text is a name to show as code (a method's contract name).
    pub code: bool,
}

impl Cell {
    /// A cell of text.
    pub fn text(text: impl Into<String>) -> Self {
        Self {
            text: text.into(),
            code: false,
        }
    }
    /// A cell holding a name shown as code.
    pub fn code(text: impl Into<String>) -> Self {
        Self {
            text: text.into(),
            code: true,
        }
    }
}

/// A figure: a PNG with its title and caption.
#[derive(Debug, Clone)]
pub struct Figure {
    /// Path of the PNG relative to the document's directory (`/`-separated).
    pub file: String,
    /// Short title (alt text).
    pub title: String,
    /// What it shows, one paragraph.
    pub caption: String,
    /// Width and height of the PNG, pixels.
    pub size: (u32, u32),
    /// The PNG's bytes, or why it was not drawn.
    pub png: Result<Vec<u8>, String>,
}

impl Document {
    /// Every piece of text of the document that a reader sees (headings, paragraphs,
    /// notes, list items, column headers, cells, figure titles and captions), in
    /// document order: what both renderings must carry.
    pub fn texts(&self) -> Vec<&str> {
        fn blocks<'a>(bs: &'a [Block], out: &mut Vec<&'a str>) {
            for b in bs {
                match b {
                    Block::Paragraph(t) | Block::Note(t) | Block::Preformatted(t) => out.push(t),
                    Block::List(items) => out.extend(items.iter().map(String::as_str)),
                    Block::Table(t) => {
                        out.extend(t.columns.iter().map(|c| c.header.as_str()));
                        for row in &t.rows {
                            out.extend(row.iter().map(|c| c.text.as_str()));
                        }
                    }
                    Block::Figure(f) => {
                        out.push(&f.title);
                        match &f.png {
                            Ok(_) => out.push(&f.caption),
                            Err(why) => out.push(why),
                        }
                    }
                }
            }
        }
        fn section<'a>(s: &'a Section, out: &mut Vec<&'a str>) {
            out.push(&s.title);
            blocks(&s.blocks, out);
            for sub in &s.subsections {
                section(sub, out);
            }
        }
        let mut out = vec![self.title.as_str()];
        blocks(&self.intro, &mut out);
        for s in &self.sections {
            section(s, &mut out);
        }
        out
    }

    /// Every figure of the document, in document order.
    pub fn figures(&self) -> Vec<&Figure> {
        fn blocks<'a>(bs: &'a [Block], out: &mut Vec<&'a Figure>) {
            out.extend(bs.iter().filter_map(|b| match b {
                Block::Figure(f) => Some(f),
                _ => None,
            }));
        }
        fn section<'a>(s: &'a Section, out: &mut Vec<&'a Figure>) {
            blocks(&s.blocks, out);
            for sub in &s.subsections {
                section(sub, out);
            }
        }
        let mut out = Vec::new();
        blocks(&self.intro, &mut out);
        for s in &self.sections {
            section(s, &mut out);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A document with every kind of block and text that needs escaping in one format
    /// or the other.
    fn sample() -> Document {
        Document {
            title: "Results & <notes>".into(),
            intro: vec![Block::Paragraph(
                "Cell: 6 placements x 7 poses, \"quick\".".into(),
            )],
            sections: vec![
                Section::new(
                    "Table 1: a | b",
                    vec![
                        Block::Table(Table {
                            columns: vec![
                                Column::new("case"),
                                Column::new("method"),
                                Column::quoted("2D err px (paper)"),
                            ],
                            rows: vec![
                                vec![
                                    Cell::text("hand-eye only"),
                                    Cell::code("hand-eye"),
                                    Cell::text("9.15 ± 4.51"),
                                ],
                                vec![
                                    Cell::text("failed: seed 3: x | y < z"),
                                    Cell::code("ba"),
                                    Cell::text("—"),
                                ],
                            ],
                        }),
                        Block::Note("Mean ± std over seeds.".into()),
                    ],
                ),
                Section {
                    title: "Sweeps".into(),
                    blocks: vec![Block::Paragraph("Two sweeps.".into())],
                    subsections: vec![
                        Section::new(
                            "Sweep: noise",
                            vec![Block::Figure(Figure {
                                file: "plots/a.png".into(),
                                title: "A chart".into(),
                                caption: "What it shows, 1 < 2.".into(),
                                size: (2, 1),
                                png: Ok(vec![0x89, b'P', b'N', b'G']),
                            })],
                        ),
                        Section::new(
                            "Sweep: poses",
                            vec![Block::Figure(Figure {
                                file: "plots/b.png".into(),
                                title: "B chart".into(),
                                caption: "never shown".into(),
                                size: (2, 1),
                                png: Err("nothing to plot".into()),
                            })],
                        ),
                    ],
                    side_by_side: true,
                },
                Section::new(
                    "Lists",
                    vec![
                        Block::List(vec!["first: 1 * 2".into(), "second".into()]),
                        Block::Preformatted("poses  mm\n    6  1.0\n".into()),
                    ],
                ),
            ],
        }
    }

    /// Both renderings carry every text of the model (escaped for their format), every
    /// drawn figure and no other content.
    #[test]
    fn markdown_and_html_carry_the_same_content() {
        let doc = sample();
        let md = markdown::render(&doc);
        let page = html::render(&doc);
        for t in doc.texts() {
            // Raw, or escaped as a table cell.
            assert!(
                md.contains(t) || md.contains(&markdown::cell(t)),
                "markdown lacks {t:?}"
            );
            assert!(page.contains(&html::escape(t)), "html lacks {t:?}");
        }
        // Code cells as code in both.
        assert!(md.contains("| `hand-eye` |"));
        assert!(page.contains("<code>hand-eye</code>"));
        // Quoted columns stand apart in HTML.
        assert!(page.contains("<td class=\"paper\">9.15 ± 4.51</td>"));
        // A drawn figure is linked in markdown and embedded in HTML; one not drawn says
        // why in both and is neither linked nor embedded.
        assert!(md.contains("![A chart](plots/a.png)"));
        assert!(!md.contains("](plots/b.png)"));
        assert_eq!(page.matches("src=\"data:image/png;base64,").count(), 1);
        assert!(
            md.contains("not drawn: nothing to plot")
                && page.contains("not drawn: nothing to plot")
        );
        assert!(!md.contains("never shown") && !page.contains("never shown"));
        // Headings at their levels.
        assert!(md.starts_with("# Results & <notes>\n\n"));
        assert!(md.contains("\n### Sweep: noise\n"));
        assert!(page.contains("<h3>Sweep: noise</h3>"));
        // Self-contained: no scripts, no external references.
        assert!(!page.contains("<script") && !page.contains("href="));
        assert_eq!(doc.figures().len(), 2);
    }
}
