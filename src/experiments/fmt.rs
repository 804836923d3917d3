//! Number formats shared by the runner's progress lines, the report and its prose.

/// A duration in ms as the report shows it: ms below a second, then s, then min.
pub fn time(ms: f64) -> String {
    if ms >= 60_000.0 {
        format!("{:.1} min", ms / 60_000.0)
    } else if ms >= 1000.0 {
        format!("{:.1} s", ms / 1000.0)
    } else {
        format!("{ms:.0} ms")
    }
}

/// `mean ± std`, two decimals (the paper's format).
pub fn pm(mean: f64, std: f64) -> String {
    format!("{mean:.2} ± {std:.2}")
}

/// A setting as short as it is exact to four decimals (`0.7`, `0.07`, `103.4`).
pub fn setting(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0');
    s.strip_suffix('.').unwrap_or(s).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats() {
        assert_eq!(time(12.4), "12 ms");
        assert_eq!(time(1500.0), "1.5 s");
        assert_eq!(time(90_000.0), "1.5 min");
        assert_eq!(pm(9.15, 4.51), "9.15 ± 4.51");
        assert_eq!(setting(0.7e-3 * 1e3), "0.7");
        assert_eq!(setting(0.07f64.to_radians().to_degrees()), "0.07");
        assert_eq!(setting(50.0), "50");
        assert_eq!(setting(103.4), "103.4");
    }
}
