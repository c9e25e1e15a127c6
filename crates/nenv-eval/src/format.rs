//! How numbers are written in the tables: sizes, fixed and scientific notation, means with
//! their spread over the maps.

pub fn bytes(b: u64) -> String {
    let b = b as f64;
    if b >= 1024.0 * 1024.0 {
        format!("{:.2} MiB", b / (1024.0 * 1024.0))
    } else if b >= 1024.0 {
        format!("{:.1} KiB", b / 1024.0)
    } else {
        format!("{b:.0} B")
    }
}

pub fn num(x: Option<f64>, digits: usize) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        Some(v) if v.is_infinite() => "inf".into(),
        _ => "-".into(),
    }
}

pub fn sci(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.3e}"),
        _ => "-".into(),
    }
}

/// The mean of the finite values; NaN when there is none.
pub fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// `mean ± std` (population std over the maps), or the value alone for one map.
pub fn mean_std(v: impl Iterator<Item = f64>, digits: usize) -> String {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return "-".into();
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    if v.len() == 1 {
        return format!("{m:.digits$}");
    }
    let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt();
    format!("{m:.digits$} ± {sd:.digits$}")
}

/// [`mean_std`] in scientific notation.
pub fn mean_std_sci(v: impl Iterator<Item = f64>) -> String {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return "-".into();
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    if v.len() == 1 {
        return format!("{m:.2e}");
    }
    let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt();
    format!("{m:.2e} ± {sd:.1e}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formatting_helpers() {
        assert_eq!(bytes(512), "512 B");
        assert_eq!(bytes(2048), "2.0 KiB");
        assert_eq!(bytes(3 * 1024 * 1024), "3.00 MiB");
        assert_eq!(num(None, 2), "-");
        assert_eq!(num(Some(f64::INFINITY), 2), "inf");
        assert_eq!(sci(Some(f64::NAN)), "-");
        assert_eq!(mean_std([1.0, 3.0].into_iter(), 1), "2.0 ± 1.0");
        assert_eq!(mean_std([2.0].into_iter(), 2), "2.00");
        assert_eq!(mean_std(std::iter::empty(), 2), "-");
        assert_eq!(mean_std_sci([1e-3, 3e-3].into_iter()), "2.00e-3 ± 1.0e-3");
        assert!(mean(std::iter::empty()).is_nan());
    }
}
