//! `v2xpnp keygen --agent cav1 --out DIR [--role cav] [--trust-store FILE]`: a new
//! Ed25519 signing key for one agent (issue 14 item 3).
//!
//! Writes `DIR/<agent>.key` (the secret key's 64 hex digits after a comment line,
//! created with mode 0600; an existing file is never replaced) for the agent
//! node's `signing_key`, prints the trust-store entry with the public key, and with
//! `--trust-store` appends that entry to the file the fusion nodes read (creating
//! it with its `agents:` line; an agent listed already is an error). The key comes
//! from the operating system's random source (`getrandom`).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};
use clap::Args;
use v2xpnp_msgs::auth::{SecretKey, KEY_LEN};
use v2xpnp_nodes::trust::TrustStore;
use v2xpnp_vocab::AgentType;

/// `v2xpnp keygen`.
#[derive(Debug, Args)]
pub struct KeygenArgs {
    /// The agent id the key signs for (`cav1`, `rsu2`).
    #[arg(long)]
    pub agent: String,
    /// Folder for the key file `<agent>.key` (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// The agent's role in the trust store entry (`cav` or `rsu`): its messages'
    /// `agent_type` must match. Default: none checked.
    #[arg(long, value_parser = parse_role)]
    pub role: Option<AgentType>,
    /// A trust store file to append the agent's entry to (created if missing).
    #[arg(long)]
    pub trust_store: Option<PathBuf>,
}

fn parse_role(s: &str) -> Result<AgentType, String> {
    match s {
        "cav" => Ok(AgentType::Cav),
        "rsu" => Ok(AgentType::Rsu),
        _ => Err(format!("{s:?}: cav or rsu")),
    }
}

/// Runs `keygen`.
pub fn run(args: KeygenArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let id = args.agent.trim();
    if id.is_empty()
        || id
            .chars()
            .any(|c| c.is_whitespace() || c == ':' || c == '/')
    {
        bail!(
            "--agent {:?}: an agent id without spaces, ':' or '/'",
            args.agent
        );
    }
    if let Some(store) = &args.trust_store {
        if store.exists() && TrustStore::load(store)?.contains(id) {
            bail!("{} lists {id} already", store.display());
        }
    }
    let mut seed = [0u8; KEY_LEN];
    getrandom::getrandom(&mut seed)
        .map_err(|e| anyhow::anyhow!("the operating system's random source: {e}"))?;
    let key = SecretKey::from_seed(seed);
    seed.fill(0);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let path = args.out.join(format!("{id}.key"));
    write_secret(
        &path,
        &format!(
            "# v2xpnp Ed25519 signing key of agent {id} (secret: mode 0600; public key {})\n{}\n",
            key.public_key(),
            key.to_hex()
        ),
    )?;
    let entry = TrustStore::entry_line(id, &key.public_key(), args.role);
    writeln!(
        out,
        "wrote {} (signing_key of {id}'s agent node)",
        path.display()
    )?;
    if let Some(store) = &args.trust_store {
        append_entry(store, &entry)?;
        writeln!(out, "appended {id} to {}", store.display())?;
    }
    write!(out, "trust store entry (under `agents:`):\n{entry}")?;
    Ok(())
}

/// Creates `path` with mode 0600 (never replacing a file) and writes `text`.
fn write_secret(path: &Path, text: &str) -> anyhow::Result<()> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        options.mode(0o600);
    }
    let mut f = options.open(path).with_context(|| {
        format!(
            "creating {} (an existing key is never replaced)",
            path.display()
        )
    })?;
    f.write_all(text.as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| format!("writing {}", path.display()))
}

/// Appends `entry` to the trust store `path` (created with `agents:` if missing),
/// and checks that the result still loads.
fn append_entry(path: &Path, entry: &str) -> anyhow::Result<()> {
    let mut text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            "# v2xpnp trust store: agent id -> Ed25519 public key (v2xpnp keygen)\nagents:\n"
                .to_string()
        }
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    if !text.is_empty() && !text.ends_with('\n') {
        text.push('\n');
    }
    text.push_str(entry);
    TrustStore::parse(&text, &path.display().to_string()).with_context(|| {
        format!(
            "{} would not load with {entry:?} appended (is `agents:` its last mapping?)",
            path.display()
        )
    })?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn writes_a_private_key_and_a_trust_store_that_loads() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("trust.yaml");
        let keys = dir.path().join("keys");
        for (agent, role) in [("cav1", Some(AgentType::Cav)), ("rsu1", None)] {
            let mut out = Vec::new();
            run(
                KeygenArgs {
                    agent: agent.into(),
                    out: keys.clone(),
                    role,
                    trust_store: Some(store.clone()),
                },
                &mut out,
            )
            .unwrap();
            let printed = String::from_utf8(out).unwrap();
            assert!(
                printed.contains(&format!("  {agent}: {{public_key: ")),
                "{printed}"
            );
        }
        let trust = TrustStore::load(&store).unwrap();
        assert_eq!(trust.ids().collect::<Vec<_>>(), ["cav1", "rsu1"]);
        assert_eq!(trust.get("cav1").unwrap().role, Some(AgentType::Cav));
        let path = keys.join("cav1.key");
        let key = SecretKey::read_file(&path).unwrap();
        assert_eq!(trust.get("cav1").unwrap().public_key, key.public_key());
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
            // What the agent node reads.
            v2xpnp_nodes::agent::read_signing_key(&path).unwrap();
        }
        // Two keys differ; an agent twice and an existing key file are refused.
        let other = SecretKey::read_file(&keys.join("rsu1.key")).unwrap();
        assert_ne!(other.public_key(), key.public_key());
        let again = |trust_store| {
            run(
                KeygenArgs {
                    agent: "cav1".into(),
                    out: keys.clone(),
                    role: None,
                    trust_store,
                },
                &mut Vec::new(),
            )
            .unwrap_err()
            .to_string()
        };
        assert!(again(Some(store.clone())).contains("lists cav1 already"));
        assert!(again(None).contains("never replaced"));
    }

    #[cfg(unix)]
    #[test]
    fn a_key_file_others_can_read_is_refused() {
        use std::os::unix::fs::PermissionsExt as _;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("k.key");
        std::fs::write(&path, SecretKey::from_seed([1; 32]).to_hex()).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let err = v2xpnp_nodes::agent::read_signing_key(&path)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("mode 0644") && err.contains("chmod 600"),
            "{err}"
        );
    }
}
