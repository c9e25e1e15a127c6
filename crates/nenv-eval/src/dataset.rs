//! Statistics over a dataset of maps: each method's measures summarised over the maps it was
//! measured on (mean and population standard deviation, as the tables' `mean ± std`, with the
//! median and the extremes), for the report that `nenv eval --each` merges from one report per
//! map. Every numeric measure of a [`Row`] is summarised, by its report.json name.

use crate::format::num;
use crate::row::Row;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// One measure over the maps (finite values only).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// How many maps gave a finite value.
    pub n: usize,
    pub mean: f64,
    /// Population standard deviation (0 for one map).
    pub std: f64,
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Stat {
    /// The statistics of the finite values of `values`; `None` when there is none.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Stat> {
        let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n as f64;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        Some(Stat {
            n,
            mean,
            std: var.sqrt(),
            median,
            min: v[0],
            max: v[n - 1],
        })
    }
}

/// One method over the maps.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct MethodStats {
    pub method: String,
    /// Maps with a row of this method that did not fail.
    pub maps: usize,
    /// Maps whose row of this method failed.
    pub failed: usize,
    /// Each numeric measure (report.json's name: `kl`, `psnr_db`, ...) over those maps.
    pub measures: BTreeMap<String, Stat>,
}

/// A map that gave no row at all (it failed before any method ran), with its error.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct MapFailure {
    pub map: String,
    pub error: String,
}

/// Every method over every map of a dataset.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Dataset {
    /// The maps with rows, in order.
    pub maps: Vec<String>,
    pub methods: Vec<MethodStats>,
    /// Maps without rows (their per-map run failed), named by the caller.
    pub failures: Vec<MapFailure>,
}

impl Dataset {
    /// The statistics of `rows` (the rows of all maps together), method by method in order of
    /// first appearance. A row of method `-` (a map that failed to load) counts as a failure of
    /// that map.
    pub fn of(rows: &[Row]) -> Dataset {
        let mut maps: Vec<String> = Vec::new();
        let mut methods: Vec<String> = Vec::new();
        let mut failures = Vec::new();
        for r in rows {
            if r.method == "-" {
                failures.push(MapFailure {
                    map: r.map.clone(),
                    error: r.error.clone().unwrap_or_default(),
                });
                continue;
            }
            if !maps.contains(&r.map) {
                maps.push(r.map.clone());
            }
            if !methods.contains(&r.method) {
                methods.push(r.method.clone());
            }
        }
        let methods = methods
            .into_iter()
            .map(|m| {
                let of_method: Vec<&Row> = rows.iter().filter(|r| r.method == m).collect();
                let ok: Vec<serde_json::Value> = of_method
                    .iter()
                    .filter(|r| r.error.is_none())
                    .filter_map(|r| serde_json::to_value(r).ok())
                    .collect();
                let mut names: Vec<String> = Vec::new();
                for v in &ok {
                    if let Some(o) = v.as_object() {
                        for (k, x) in o {
                            if x.is_number() && !names.contains(k) {
                                names.push(k.clone());
                            }
                        }
                    }
                }
                let measures = names
                    .into_iter()
                    .filter_map(|k| {
                        let s = Stat::of(ok.iter().filter_map(|v| v[&k].as_f64()))?;
                        Some((k, s))
                    })
                    .collect();
                MethodStats {
                    failed: of_method.len() - ok.len(),
                    maps: ok.len(),
                    method: m,
                    measures,
                }
            })
            .collect();
        Dataset {
            maps,
            methods,
            failures,
        }
    }

    /// One method's statistics.
    pub fn method(&self, label: &str) -> Option<&MethodStats> {
        self.methods.iter().find(|m| m.method == label)
    }
}

/// The measures of the dataset table: (report.json name, column title, digits).
const COLUMNS: [(&str, &str, usize); 6] = [
    ("kl", "KL(F\\|\\|I)", 4),
    ("chi2", "chi-square", 4),
    ("psnr_db", "PSNR dB", 2),
    ("render_relmse_equal_spp", "relMSE equal spp", 4),
    ("render_relmse_equal_time", "relMSE equal time", 4),
    ("sample_mps", "sample M/s", 2),
];

/// The Markdown section of a dataset: per method and measure, median and worst (largest) over
/// the maps beside the mean ± std of the table before it, then the maps that gave no rows.
pub fn markdown(d: &Dataset) -> String {
    let mut s = format!(
        "\n## Over the dataset ({} maps): median [min, max]\n\n| method | maps | failed |",
        d.maps.len()
    );
    for (_, title, _) in COLUMNS {
        let _ = write!(s, " {title} |");
    }
    s.push_str("\n|---|---:|---:|");
    s.push_str(&"---:|".repeat(COLUMNS.len()));
    s.push('\n');
    for m in &d.methods {
        let _ = write!(s, "| {} | {} | {} |", m.method, m.maps, m.failed);
        for (key, _, digits) in COLUMNS {
            match m.measures.get(key) {
                Some(st) => {
                    let _ = write!(
                        s,
                        " {} [{}, {}] |",
                        num(Some(st.median), digits),
                        num(Some(st.min), digits),
                        num(Some(st.max), digits)
                    );
                }
                None => s.push_str(" - |"),
            }
        }
        s.push('\n');
    }
    if !d.failures.is_empty() {
        let _ = writeln!(s, "\nMaps without results:\n");
        for f in &d.failures {
            let _ = writeln!(s, "- {}: {}", f.map, f.error.replace('\n', " "));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::methods::MethodSpec;

    fn row(map: &str, label: &str, kl: Option<f64>) -> Row {
        let mut r = Row::new(map, label, &MethodSpec::parse(label).unwrap(), None);
        r.kl = kl;
        r
    }

    #[test]
    fn statistics_skip_non_finite_values_and_take_the_middle() {
        let s = Stat::of([3.0, 1.0, f64::NAN, 2.0, 10.0]).unwrap();
        assert_eq!((s.n, s.median, s.min, s.max), (4, 2.5, 1.0, 10.0));
        assert!((s.mean - 4.0).abs() < 1e-12);
        assert!((s.std - (12.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(Stat::of([2.0]).unwrap().std, 0.0);
        assert!(Stat::of([f64::INFINITY]).is_none());
    }

    #[test]
    fn a_dataset_counts_failed_rows_and_maps_apart() {
        let mut bad = row("b", "hier", None);
        bad.error = Some("broke".into());
        let rows = vec![
            row("a", "pc", Some(0.01)),
            row("a", "hier", Some(0.03)),
            row("b", "pc", Some(0.02)),
            bad,
            Row::failed("c", "-", "c: not an image"),
        ];
        let d = Dataset::of(&rows);
        assert_eq!(d.maps, ["a", "b"]);
        let pc = d.method("pc").unwrap();
        assert_eq!((pc.maps, pc.failed), (2, 0));
        let kl = pc.measures["kl"];
        assert!((kl.mean - 0.015).abs() < 1e-12 && (kl.std - 0.005).abs() < 1e-12);
        let hier = d.method("hier").unwrap();
        assert_eq!((hier.maps, hier.failed), (1, 1));
        assert_eq!(d.failures.len(), 1);
        assert_eq!(d.failures[0].map, "c");
        let md = markdown(&d);
        assert!(
            md.contains("| pc | 2 | 0 | 0.0150 [0.0100, 0.0200] |"),
            "{md}"
        );
        assert!(md.contains("- c: c: not an image"), "{md}");
        // Read back from JSON as written.
        let back: Dataset = serde_json::from_str(&serde_json::to_string(&d).unwrap()).unwrap();
        assert_eq!(back.method("pc").unwrap().measures["kl"], kl);
    }
}
