//! The calibration engine against stored references, and the source's shape: the `ba`
//! golden regression (`golden_ba`), the camera model and hand-eye solvers against
//! OpenCV (`opencv_fixtures`), the committed fuzzing corpora replayed
//! (`fuzz_regression`), the layer order of ARCHITECTURE.md (`layers`), and the file
//! formats' document against the writers (`formats_doc`), `ba` against the
//! independent Python reference's committed results (`reference_ba`), and the
//! library's not printing (`no_print`).

mod formats_doc;
mod fuzz_regression;
mod golden_ba;
mod layers;
mod no_print;
mod opencv_fixtures;
mod reference_ba;
