//! One module per subcommand.

pub mod batch;
pub mod bench;
pub mod conventions;
pub mod eval;
pub mod info;
pub mod model_info;
pub mod pdf;
pub mod prepare;
pub mod render;
pub mod sample;
pub mod sampler;
pub mod train;

/// An image size on the command line, `WxH` (e.g. `256x128`), each side 1..=8192.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Resolution(pub usize, pub usize);

impl std::str::FromStr for Resolution {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("bad resolution {s:?} (expected WxH, e.g. 256x128)");
        let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let w: usize = w.trim().parse().map_err(|_| bad())?;
        let h: usize = h.trim().parse().map_err(|_| bad())?;
        let (mw, mh) = (nenv_core::map::MAX_WIDTH, nenv_core::map::MAX_HEIGHT);
        if w == 0 || h == 0 || w > mw || h > mh {
            return Err(format!("resolution {w}x{h} is outside 1x1..{mw}x{mh}"));
        }
        Ok(Resolution(w, h))
    }
}

/// A progress bar on stderr for `total` units of long work (hidden for short work, and by
/// indicatif when stderr is not a terminal).
pub fn progress_bar(total: u64, unit: &str) -> indicatif::ProgressBar {
    if total < 1 << 22 {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    let template = format!("{{bar:40}} {{human_pos}}/{{human_len}} {unit} ({{eta}} left)");
    if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
        bar.set_style(style);
    }
    bar
}

/// Loads a map for a command: invalid pixels are an error unless `replace_invalid`, in which case
/// they become 0 and each replacement summary is printed as a warning naming the file.
pub fn load_map_for_cli(
    path: &std::path::Path,
    replace_invalid: bool,
) -> nenv_core::Result<nenv_core::io::LoadedMap> {
    use nenv_core::io::{load_map, InvalidPolicy, LoadOptions};
    let opts = LoadOptions {
        invalid: if replace_invalid {
            InvalidPolicy::ReplaceWithZero
        } else {
            InvalidPolicy::Error
        },
    };
    let loaded = load_map(path, &opts).map_err(replace_invalid_hint)?;
    for w in loaded.warnings() {
        crate::warn!("{}: {w}", path.display());
    }
    Ok(loaded)
}

/// Invalid pixels, with the hint to pass `--replace-invalid` (only the commands that have the
/// flag say to pass it); other errors unchanged.
pub fn replace_invalid_hint(e: nenv_core::NenvError) -> nenv_core::NenvError {
    match e {
        nenv_core::NenvError::InvalidPixels { path, reason } => {
            nenv_core::NenvError::InvalidPixels {
                path,
                reason: format!("{reason} (pass --replace-invalid to replace them with 0)"),
            }
        }
        other => other,
    }
}
