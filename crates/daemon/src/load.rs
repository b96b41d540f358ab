//! Loading the configuration file and the mission it names.
//!
//! The core parses text; this module reads the files, resolves the mission
//! path against the configuration's folder, and leaves the mission format to
//! the file's content (`mxd_core::mission::import`: a `QGC WPL 110` header,
//! a QGroundControl plan or the project's JSON, whatever the file's name).
//! Errors carry the file name so an operator knows which file to fix. The
//! configuration's link section becomes `mxd_link`'s `LinkConfig` here too.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use mxd_core::config::Config;
use mxd_core::mission::{Mission, import_mission};
use mxd_link::LinkConfig;

/// A configuration together with the mission it names.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub config: Config,
    pub config_path: PathBuf,
    pub mission: Mission,
    pub mission_path: PathBuf,
    /// SHA-256 of the mission file as read: what a signed launch names.
    pub mission_sha256: String,
}

/// Reads and validates `config_path`, then the mission (or `mission_override`).
pub fn load(config_path: &Path, mission_override: Option<&Path>) -> Result<Loaded> {
    let text = std::fs::read_to_string(config_path)
        .with_context(|| format!("reading configuration {}", config_path.display()))?;
    let config =
        Config::from_toml_str(&text).with_context(|| format!("in {}", config_path.display()))?;
    let base = config_path.parent().unwrap_or(Path::new("."));
    let config = with_link_files_checked(config, base)
        .with_context(|| format!("in {}", config_path.display()))?;
    let mission_path = match mission_override {
        Some(path) => path.to_path_buf(),
        None => base.join(&config.mission.path),
    };
    let (mission, mission_sha256) = load_mission_hashed(&mission_path, &config)?;
    Ok(Loaded {
        config,
        config_path: config_path.to_path_buf(),
        mission,
        mission_path,
        mission_sha256,
    })
}

/// Reads and validates one configuration file.
pub fn load_config(path: &Path) -> Result<Config> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading configuration {}", path.display()))?;
    let config = Config::from_toml_str(&text).with_context(|| format!("in {}", path.display()))?;
    with_link_files_checked(config, path.parent().unwrap_or(Path::new(".")))
        .with_context(|| format!("in {}", path.display()))
}

/// Resolves the signing key and timestamp files against the configuration's
/// folder and reads them now, so a key others can read or a damaged
/// timestamp file stops the start with the file's name instead of failing
/// the link later.
fn with_link_files_checked(mut config: Config, base: &Path) -> Result<Config> {
    let Some(key_file) = config.link.signing_key_file.take() else {
        return Ok(config);
    };
    let key_file = base.join(key_file);
    let timestamps = base.join(config.link.signing_timestamp_file(&key_file));
    mxd_link::signing::SigningKey::load(&key_file).context("link.signing_key_file")?;
    mxd_link::signing::TimestampFile::new(timestamps.clone())
        .read()
        .context("link.signing_timestamps")?;
    config.link.signing_key_file = Some(key_file);
    config.link.signing_timestamps = Some(timestamps);
    Ok(config)
}

/// Validates one mission file against a configuration's limits.
pub fn check_mission(path: &Path, config_path: &Path) -> Result<Mission> {
    load_mission(path, &load_config(config_path)?)
}

/// The link settings the configuration asks for.
pub fn link_config(config: &Config, tlog: Option<PathBuf>) -> LinkConfig {
    let mut link = LinkConfig::from_section(&config.link);
    link.tlog_path = tlog;
    link.flat_terrain = config.mission.terrain == mxd_core::mission::Terrain::Flat;
    if link.flat_terrain {
        link.streams.push(mxd_link::terrain::request_stream());
    }
    link
}

/// Where a default file named relative to the repository (or install)
/// root, like `config/sitl-copter.toml`, is looked for: the working folder
/// and its parents (running from anywhere inside a checkout), the
/// executable's folder and its parents (`target/debug/mxd` finds the checkout
/// it was built in), then the checkout this binary was compiled from.
pub fn default_roots() -> Vec<PathBuf> {
    let mut roots = Vec::new();
    let mut push_ancestors = |start: PathBuf| {
        for dir in start.ancestors() {
            roots.push(dir.to_path_buf());
        }
    };
    if let Ok(cwd) = std::env::current_dir() {
        push_ancestors(cwd);
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_path_buf))
    {
        push_ancestors(dir);
    }
    if let Some(checkout) = Path::new(env!("CARGO_MANIFEST_DIR")).ancestors().nth(2) {
        roots.push(checkout.to_path_buf());
    }
    roots
}

/// The first root in [`default_roots`] that holds `relative`; the error
/// lists every place tried.
pub fn find_root_holding(relative: &Path) -> Result<PathBuf> {
    let roots = default_roots();
    if let Some(root) = roots.iter().find(|r| r.join(relative).is_file()) {
        return Ok(root.clone());
    }
    bail!(not_found(
        &roots.iter().map(|r| r.join(relative)).collect::<Vec<_>>()
    ))
}

/// The daemon's configuration when none is named: `config/mxd.toml` in a
/// checkout ([`default_roots`]), else the installed `/etc/mxd/mxd.toml`.
pub fn default_daemon_config() -> Result<PathBuf> {
    let mut tried: Vec<PathBuf> = default_roots()
        .iter()
        .map(|r| r.join("config/mxd.toml"))
        .collect();
    tried.push(PathBuf::from("/etc/mxd/mxd.toml"));
    match tried.iter().find(|p| p.is_file()) {
        Some(path) => Ok(path.clone()),
        None => bail!(not_found(&tried)),
    }
}

fn not_found(tried: &[PathBuf]) -> String {
    let tried: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
    format!(
        "no configuration found; looked for:\n  {}\npass --config to name one",
        tried.join("\n  ")
    )
}

/// Reads one mission file in either format and validates it.
pub fn load_mission(path: &Path, config: &Config) -> Result<Mission> {
    load_mission_hashed(path, config).map(|(mission, _)| mission)
}

/// [`load_mission`] and the SHA-256 of the bytes it parsed, read once.
pub fn load_mission_hashed(path: &Path, config: &Config) -> Result<(Mission, String)> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading mission {}", path.display()))?;
    let hash = mxd_operator::command::mission_sha256(&bytes);
    let text = String::from_utf8(bytes)
        .with_context(|| format!("reading mission {}: not UTF-8", path.display()))?;
    let limits = &config.mission_limits();
    let id = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("qgc-plan");
    let parsed = import_mission(&text, id, limits).map(|(_, mission)| mission);
    match parsed {
        Ok(mission) => Ok((mission, hash)),
        Err(errors) => bail!("mission {} is not valid:\n{errors}", path.display()),
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    /// A signing key others may read stops the start, naming the key and
    /// the setting; a relative key path is the configuration folder's.
    #[test]
    fn a_signing_key_others_can_read_is_refused_at_load() {
        let dir = std::env::temp_dir().join(format!("mxd-load-signing-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let config = dir.join("mxd.toml");
        std::fs::write(&config, "[link]\nsigning_key_file = \"signing.key\"\n").unwrap();
        let key = dir.join("signing.key");
        std::fs::write(&key, "passphrase\n").unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o640)).unwrap();
        let err = format!("{:#}", load_config(&config).unwrap_err());
        assert!(
            err.contains("link.signing_key_file") && err.contains("chmod 600"),
            "{err}"
        );
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let loaded = load_config(&config).unwrap();
        assert_eq!(loaded.link.signing_key_file, Some(key.clone()));
        let link = link_config(&loaded, None);
        let signing = link.signing.expect("signing on");
        assert_eq!(signing.key_file, key);
        assert_eq!(signing.timestamp_file, dir.join("signing.key.timestamps"));
    }
}
