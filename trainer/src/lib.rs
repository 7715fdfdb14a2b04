//! The headless command line's library: every subcommand (train, eval, demos, idm-check,
//! sweep, report, fidelity, bench), the checkpoint format and the file helpers they share. The `acssil`
//! binary parses arguments and calls into it; tests and fuzz harnesses call it directly.

pub mod bench;
pub mod checkpoint;
pub mod demos;
pub mod eval;
pub mod fidelity;
pub mod idm_check;
pub mod metrics;
pub mod report;
pub mod sweep;
pub mod train;

/// `--method`'s parser: the names of `Method::ALL`, which clap lists in `--help` and in its
/// refusal of any other name.
pub fn method_parser() -> impl clap::builder::TypedValueParser<Value = acssil_core::config::Method> {
    use acssil_core::config::Method;
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(Method::ALL.map(Method::name))
        .map(|name| name.parse::<Method>().expect("a name of Method::ALL"))
}

/// Writes `bytes` to `path` through a temporary file and a rename, so a crash never leaves a
/// half-written file under the real name; on failure the temporary file is removed.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    use anyhow::Context;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    if let Err(e) = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path)) {
        // A half-written temporary only takes space from the next try; the real file is untouched.
        let _ = std::fs::remove_file(&tmp);
        let full = if e.kind() == std::io::ErrorKind::StorageFull { " (the disk is full)" } else { "" };
        return Err(anyhow::Error::new(e).context(format!("could not write {}{full}", path.display())));
    }
    Ok(())
}
