//! One module per subcommand.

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
        let max = nenv_core::map::MAX_WIDTH.max(nenv_core::map::MAX_HEIGHT);
        if w == 0 || h == 0 || w > max || h > max {
            return Err(format!("resolution {w}x{h} is outside 1x1..{max}x{max}"));
        }
        Ok(Resolution(w, h))
    }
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
    let loaded = load_map(path, &opts)?;
    for w in loaded.warnings() {
        eprintln!("warning: {}: {w}", path.display());
    }
    Ok(loaded)
}
