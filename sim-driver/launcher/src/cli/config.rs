//! `tandem config`: print the built-in default configuration, check a file.

use anyhow::Result;
use std::path::Path;
use tandem_stages::TandemConfig;

/// `tandem config print-default`.
pub fn print_default() -> Result<()> {
    print!("{}", TandemConfig::default().to_toml());
    Ok(())
}

/// `tandem config check FILE`.
pub fn check(file: &Path) -> Result<()> {
    TandemConfig::from_file(file)
        .map(|_| println!("{}: ok", file.display()))
        .map_err(Into::into)
}
