//! The thesis's published trial results, for printing beside ours (thesis 4.1–4.3, Tables 2–4).
//!
//! Its predictors map to ours as: "real network" (no prediction) = `hold`, "smoothed LKF" =
//! `sg-lkf`, "smoothed UKF" = `sg-ukf`. Its latencies are 200, 400 and 800 ms; its no-latency
//! "standard spending time" is about 2850 ms (thesis 4.1). Table 3's SSE and Table 4's compute
//! time are over 340 frames; Table 4's rows are the horizons 5+2, 10+2 and 20+2 frames, which are
//! the same 200, 400 and 800 ms.

/// The thesis's no-latency completion time ("standard spending time"), ms.
pub const STANDARD_MS: f64 = 2850.0;

/// Frames the thesis's Tables 3 and 4 are measured over.
pub const FRAMES: f64 = 340.0;

/// Thesis Table 2: (predictor, latency ms, mean completion time ms, deviation dt ms).
pub const TABLE2: [(&str, f64, f64, f64); 9] = [
    ("hold", 200.0, 3108.0, 258.0),
    ("hold", 400.0, 3351.0, 501.0),
    ("hold", 800.0, 3876.0, 1026.0),
    ("sg-lkf", 200.0, 2873.0, 23.0),
    ("sg-lkf", 400.0, 2985.0, 135.0),
    ("sg-lkf", 800.0, 3207.0, 357.0),
    ("sg-ukf", 200.0, 2893.0, 43.0),
    ("sg-ukf", 400.0, 3021.0, 171.0),
    ("sg-ukf", 800.0, 3483.0, 633.0),
];

/// Thesis Table 3: (predictor, latency ms, SSE over 340 frames, degree²).
pub const TABLE3: [(&str, f64, f64); 6] = [
    ("sg-lkf", 200.0, 5769.0),
    ("sg-lkf", 400.0, 17312.0),
    ("sg-lkf", 800.0, 49179.0),
    ("sg-ukf", 200.0, 9035.0),
    ("sg-ukf", 400.0, 22634.0),
    ("sg-ukf", 800.0, 57729.0),
];

/// Thesis Table 4: (predictor, latency ms, compute time over 340 frames, ms).
pub const TABLE4: [(&str, f64, f64); 6] = [
    ("sg-lkf", 200.0, 67.0),
    ("sg-lkf", 400.0, 76.0),
    ("sg-lkf", 800.0, 153.0),
    ("sg-ukf", 200.0, 631.0),
    ("sg-ukf", 400.0, 1022.0),
    ("sg-ukf", 800.0, 1772.0),
];

/// Thesis Table 2's cell for a predictor and latency: (mean ms, dt ms). At 0 ms, `hold` gets the
/// standard time.
pub fn table2(filter: &str, latency_ms: f64) -> Option<(f64, f64)> {
    if filter == "hold" && latency_ms == 0.0 {
        return Some((STANDARD_MS, 0.0));
    }
    TABLE2
        .iter()
        .find(|(f, l, _, _)| *f == filter && *l == latency_ms)
        .map(|(_, _, m, d)| (*m, *d))
}

fn cell(table: &[(&str, f64, f64)], filter: &str, latency_ms: f64) -> Option<f64> {
    table
        .iter()
        .find(|(f, l, _)| *f == filter && *l == latency_ms)
        .map(|(_, _, v)| *v)
}

/// Thesis Table 3's SSE over 340 frames, degree².
pub fn table3(filter: &str, latency_ms: f64) -> Option<f64> {
    cell(&TABLE3, filter, latency_ms)
}

/// Thesis Table 4's compute time over 340 frames, ms.
pub fn table4(filter: &str, latency_ms: f64) -> Option<f64> {
    cell(&TABLE4, filter, latency_ms)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deviations_are_the_means_less_the_standard_time() {
        // The thesis's dt is its mean less 2850 ms: a check that the numbers were copied right.
        for (f, l, m, d) in TABLE2 {
            assert!(
                (m - STANDARD_MS - d).abs() < 1.0,
                "{f} at {l} ms: {m} - {STANDARD_MS} != {d}"
            );
        }
        assert_eq!(table2("hold", 0.0), Some((2850.0, 0.0)));
        assert_eq!(table2("sg-lkf", 400.0), Some((2985.0, 135.0)));
        assert_eq!(table2("lkf", 200.0), None);
        assert_eq!(table3("sg-ukf", 800.0), Some(57729.0));
        assert_eq!(table4("sg-lkf", 200.0), Some(67.0));
    }
}
