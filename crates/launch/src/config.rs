//! The graph file.
//!
//! ```toml
//! domain = "cgfm"            # optional; `cgfm launch --domain` overrides it
//! stop_timeout_ms = 2000     # optional; SIGTERM → SIGKILL grace when stopping
//!
//! [[stage]]
//! name = "source"                 # required, unique; letters, digits, '-', '_'
//! command = "cgfm-frame-source"   # required; a path or a name (see resolve_command)
//! args = ["--width", "320"]       # optional
//! env = { CGFM_LOG = "debug" }    # optional
//! rate_hz = 30                    # optional; passed as CGFM_RATE_HZ
//! heap_reserve_mib = 48           # optional; prefault and keep a heap this large
//!                                 # (passed as CGFM_HEAP_RESERVE_MIB; docs/drills.md)
//! restart = "on-failure"          # never | on-failure | always (default on-failure)
//! max_restarts = 5                # within restart_window_s, then the stage stays down
//! restart_window_s = 60
//! restart_delay_ms = 100          # doubles per restart in the window ...
//! max_restart_delay_ms = 5000     # ... up to this
//! health_timeout_ms = 2000        # no heartbeat for this long → kill and respawn
//! startup_timeout_ms = 5000       # first heartbeat must come within this
//!
//! [stage.bridge]                  # optional; the bridge stage's own table (cgfm-bridge)
//! ```
//!
//! A stage's `bridge` table is not read here: it reaches the process as TOML text in
//! `CGFM_BRIDGE_CONFIG`, and `cgfm-bridge` checks it (docs/multi-host.md).
//!
//! Keys are checked by hand (not only by serde) so that every refusal names the file,
//! the stage and the key.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use toml::{Table, Value};

use crate::resolve_command;

const TOP_LEVEL_KEYS: &[&str] = &["domain", "stop_timeout_ms", "stage"];
const STAGE_KEYS: &[&str] = &[
    "name",
    "command",
    "args",
    "env",
    "rate_hz",
    "heap_reserve_mib",
    "restart",
    "max_restarts",
    "restart_window_s",
    "restart_delay_ms",
    "max_restart_delay_ms",
    "health_timeout_ms",
    "startup_timeout_ms",
    "bridge",
];

/// Where a stage's `bridge` table goes (as TOML text).
pub const BRIDGE_CONFIG_ENV: &str = "CGFM_BRIDGE_CONFIG";

/// Where a stage's `heap_reserve_mib` goes.
pub const HEAP_RESERVE_ENV: &str = "CGFM_HEAP_RESERVE_MIB";

/// Environment variables the launcher sets itself; a stage's `env` may not override them.
const RESERVED_ENV: &[&str] = &[
    "CGFM_DOMAIN",
    "CGFM_STAGE",
    "CGFM_RATE_HZ",
    BRIDGE_CONFIG_ENV,
    HEAP_RESERVE_ENV,
];

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    OnFailure,
    Always,
}

/// One stage of the graph, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct StageConfig {
    pub name: String,
    /// The command as written in the file.
    pub command: String,
    /// The executable it resolved to.
    pub program: PathBuf,
    pub args: Vec<String>,
    pub env: BTreeMap<String, String>,
    pub rate_hz: Option<f64>,
    pub restart: RestartPolicy,
    pub max_restarts: u32,
    pub restart_window: Duration,
    pub restart_delay: Duration,
    pub max_restart_delay: Duration,
    pub health_timeout: Duration,
    pub startup_timeout: Duration,
}

/// The whole graph file, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct GraphConfig {
    pub file: PathBuf,
    pub domain: Option<String>,
    pub stop_timeout: Duration,
    pub stages: Vec<StageConfig>,
}

/// Why a graph file was refused. Every variant names the file; stage errors name the
/// stage (`#N` when it has no usable name) and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: invalid TOML: {message}")]
    Syntax { file: PathBuf, message: String },
    #[error("{file}: unknown key `{key}` at top level (expected one of: {})", TOP_LEVEL_KEYS.join(", "))]
    UnknownTopLevelKey { file: PathBuf, key: String },
    #[error("{file}: stage `{stage}`: unknown key `{key}` (expected one of: {})", STAGE_KEYS.join(", "))]
    UnknownStageKey {
        file: PathBuf,
        stage: String,
        key: String,
    },
    #[error("{file}: stage `{stage}`: missing key `{key}`")]
    MissingKey {
        file: PathBuf,
        stage: String,
        key: &'static str,
    },
    #[error("{file}: {}key `{key}`: {reason}", stage_prefix(.stage))]
    BadValue {
        file: PathBuf,
        stage: Option<String>,
        key: String,
        reason: String,
    },
    #[error("{file}: stage `{stage}`: key `name`: duplicate stage name")]
    DuplicateStage { file: PathBuf, stage: String },
    #[error("{file}: stage `{stage}`: key `command`: `{command}` not found (searched {})", display_paths(.searched))]
    MissingBinary {
        file: PathBuf,
        stage: String,
        command: String,
        searched: Vec<PathBuf>,
    },
    #[error("{file}: no `[[stage]]` entries")]
    NoStages { file: PathBuf },
}

fn stage_prefix(stage: &Option<String>) -> String {
    stage
        .as_ref()
        .map(|s| format!("stage `{s}`: "))
        .unwrap_or_default()
}

fn display_paths(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

impl GraphConfig {
    /// Reads, checks and resolves a graph file. Nothing is started.
    pub fn load(file: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(file).map_err(|source| ConfigError::Read {
            file: file.to_path_buf(),
            source,
        })?;
        let base_dir = file
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        Self::parse(&text, file, base_dir)
    }

    /// As [`Self::load`] from text; `file` is only used in messages, `base_dir` to resolve
    /// relative commands.
    pub fn parse(text: &str, file: &Path, base_dir: &Path) -> Result<Self, ConfigError> {
        let table: Table = text
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::Syntax {
                file: file.to_path_buf(),
                message: e.to_string().trim_end().to_owned(),
            })?;
        let mut reader = Reader {
            file: file.to_path_buf(),
            stage: None,
        };
        if let Some(key) = table.keys().find(|k| !TOP_LEVEL_KEYS.contains(&k.as_str())) {
            return Err(ConfigError::UnknownTopLevelKey {
                file: file.to_path_buf(),
                key: key.clone(),
            });
        }
        let domain = reader.opt_str(&table, "domain")?;
        if let Some(domain) = &domain {
            cgfm_bus::validate_name(domain).map_err(|e| reader.bad("domain", e.to_string()))?;
        }
        let stop_timeout = Duration::from_millis(
            reader
                .opt_u64(&table, "stop_timeout_ms", 1, 600_000)?
                .unwrap_or(2000),
        );
        let stage_values = match table.get("stage") {
            None => Vec::new(),
            Some(Value::Array(items)) => items.clone(),
            Some(_) => return Err(reader.bad("stage", "must be an array of tables: use [[stage]]")),
        };
        if stage_values.is_empty() {
            return Err(ConfigError::NoStages {
                file: file.to_path_buf(),
            });
        }
        let mut names = HashSet::new();
        let mut stages = Vec::new();
        for (index, value) in stage_values.iter().enumerate() {
            let Value::Table(stage_table) = value else {
                reader.stage = Some(format!("#{}", index + 1));
                return Err(reader.bad("stage", "each entry must be a table"));
            };
            let stage = reader.stage(stage_table, index, base_dir)?;
            if !names.insert(stage.name.clone()) {
                return Err(ConfigError::DuplicateStage {
                    file: file.to_path_buf(),
                    stage: stage.name,
                });
            }
            stages.push(stage);
        }
        Ok(GraphConfig {
            file: file.to_path_buf(),
            domain,
            stop_timeout,
            stages,
        })
    }
}

/// Typed access to TOML values with errors that name file, stage and key.
struct Reader {
    file: PathBuf,
    stage: Option<String>,
}

impl Reader {
    fn bad(&self, key: &str, reason: impl Into<String>) -> ConfigError {
        ConfigError::BadValue {
            file: self.file.clone(),
            stage: self.stage.clone(),
            key: key.to_owned(),
            reason: reason.into(),
        }
    }

    fn missing(&self, key: &'static str) -> ConfigError {
        ConfigError::MissingKey {
            file: self.file.clone(),
            stage: self.stage.clone().unwrap_or_default(),
            key,
        }
    }

    fn opt_str(&self, table: &Table, key: &str) -> Result<Option<String>, ConfigError> {
        match table.get(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(other) => Err(self.bad(
                key,
                format!("expected a string, found {}", other.type_str()),
            )),
        }
    }

    fn opt_u64(
        &self,
        table: &Table,
        key: &str,
        min: u64,
        max: u64,
    ) -> Result<Option<u64>, ConfigError> {
        match table.get(key) {
            None => Ok(None),
            Some(Value::Integer(n)) if (min as i128..=max as i128).contains(&i128::from(*n)) => {
                Ok(Some(*n as u64))
            }
            Some(Value::Integer(n)) => Err(self.bad(key, format!("{n} is outside {min}..={max}"))),
            Some(other) => Err(self.bad(
                key,
                format!("expected an integer, found {}", other.type_str()),
            )),
        }
    }

    fn opt_f64(&self, table: &Table, key: &str) -> Result<Option<f64>, ConfigError> {
        match table.get(key) {
            None => Ok(None),
            Some(Value::Integer(n)) => Ok(Some(*n as f64)),
            Some(Value::Float(x)) => Ok(Some(*x)),
            Some(other) => Err(self.bad(
                key,
                format!("expected a number, found {}", other.type_str()),
            )),
        }
    }

    fn stage(
        &mut self,
        table: &Table,
        index: usize,
        base_dir: &Path,
    ) -> Result<StageConfig, ConfigError> {
        // Name first, so that every later message can say which stage it is about.
        self.stage = Some(match table.get("name") {
            Some(Value::String(name)) => name.clone(),
            _ => format!("#{}", index + 1),
        });
        if let Some(key) = table.keys().find(|k| !STAGE_KEYS.contains(&k.as_str())) {
            return Err(ConfigError::UnknownStageKey {
                file: self.file.clone(),
                stage: self.stage.clone().unwrap_or_default(),
                key: key.clone(),
            });
        }
        let name = self
            .opt_str(table, "name")?
            .ok_or_else(|| self.missing("name"))?;
        cgfm_bus::validate_name(&name).map_err(|e| self.bad("name", e.to_string()))?;
        let command = self
            .opt_str(table, "command")?
            .ok_or_else(|| self.missing("command"))?;
        if command.trim().is_empty() {
            return Err(self.bad("command", "must not be empty"));
        }
        let args = match table.get("args") {
            None => Vec::new(),
            Some(Value::Array(items)) => items
                .iter()
                .map(|item| match item {
                    Value::String(s) => Ok(s.clone()),
                    other => Err(self.bad(
                        "args",
                        format!("expected strings, found {}", other.type_str()),
                    )),
                })
                .collect::<Result<_, _>>()?,
            Some(other) => {
                return Err(self.bad(
                    "args",
                    format!("expected an array of strings, found {}", other.type_str()),
                ));
            }
        };
        let mut env = match table.get("env") {
            None => BTreeMap::new(),
            Some(Value::Table(vars)) => vars
                .iter()
                .map(|(key, value)| match value {
                    _ if RESERVED_ENV.contains(&key.as_str()) => Err(self.bad(
                        "env",
                        format!("`{key}` is set by the launcher (use the stage's own keys)"),
                    )),
                    Value::String(s) => Ok((key.clone(), s.clone())),
                    other => Err(self.bad(
                        "env",
                        format!("`{key}`: expected a string, found {}", other.type_str()),
                    )),
                })
                .collect::<Result<_, _>>()?,
            Some(other) => {
                return Err(self.bad(
                    "env",
                    format!("expected a table of strings, found {}", other.type_str()),
                ));
            }
        };
        match table.get("bridge") {
            None => {}
            Some(Value::Table(bridge)) => {
                let text = toml::to_string(bridge)
                    .map_err(|e| self.bad("bridge", format!("cannot pass on: {e}")))?;
                env.insert(BRIDGE_CONFIG_ENV.to_owned(), text);
            }
            Some(other) => {
                return Err(self.bad(
                    "bridge",
                    format!(
                        "expected a table ([stage.bridge]), found {}",
                        other.type_str()
                    ),
                ));
            }
        }
        let rate_hz = self.opt_f64(table, "rate_hz")?;
        if let Some(rate_hz) = rate_hz
            && !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 10_000.0)
        {
            return Err(self.bad("rate_hz", format!("{rate_hz} must be in (0, 10000]")));
        }
        // The stage runtime reserves the heap before the stage builds (cgfm-stage).
        if let Some(mib) =
            self.opt_u64(table, "heap_reserve_mib", 1, cgfm_bus::MAX_HEAP_RESERVE_MIB)?
        {
            env.insert(HEAP_RESERVE_ENV.to_owned(), mib.to_string());
        }
        let restart = match self.opt_str(table, "restart")?.as_deref() {
            None | Some("on-failure") => RestartPolicy::OnFailure,
            Some("never") => RestartPolicy::Never,
            Some("always") => RestartPolicy::Always,
            Some(other) => {
                return Err(self.bad(
                    "restart",
                    format!("`{other}` is not one of never, on-failure, always"),
                ));
            }
        };
        let max_restarts = self
            .opt_u64(table, "max_restarts", 0, 1_000_000)?
            .unwrap_or(5) as u32;
        let restart_window = Duration::from_secs(
            self.opt_u64(table, "restart_window_s", 1, 86_400)?
                .unwrap_or(60),
        );
        let restart_delay = Duration::from_millis(
            self.opt_u64(table, "restart_delay_ms", 0, 600_000)?
                .unwrap_or(100),
        );
        let max_restart_delay = Duration::from_millis(
            self.opt_u64(table, "max_restart_delay_ms", 0, 3_600_000)?
                .unwrap_or(5000),
        );
        if max_restart_delay < restart_delay {
            return Err(self.bad(
                "max_restart_delay_ms",
                "must not be smaller than restart_delay_ms",
            ));
        }
        let health_timeout = Duration::from_millis(
            self.opt_u64(table, "health_timeout_ms", 200, 3_600_000)?
                .unwrap_or(2000),
        );
        let startup_timeout = Duration::from_millis(
            self.opt_u64(table, "startup_timeout_ms", 200, 3_600_000)?
                .unwrap_or(5000),
        );
        let program =
            resolve_command(&command, base_dir).map_err(|searched| ConfigError::MissingBinary {
                file: self.file.clone(),
                stage: name.clone(),
                command: command.clone(),
                searched,
            })?;
        Ok(StageConfig {
            name,
            command,
            program,
            args,
            env,
            rate_hz,
            restart,
            max_restarts,
            restart_window,
            restart_delay,
            max_restart_delay,
            health_timeout,
            startup_timeout,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<GraphConfig, ConfigError> {
        GraphConfig::parse(text, Path::new("graph.toml"), Path::new("/"))
    }

    const GOOD: &str = r#"
        domain = "test"
        [[stage]]
        name = "a"
        command = "/bin/sh"
        args = ["-c", "sleep 1"]
        env = { X = "1" }
        rate_hz = 2.5
        restart = "always"
    "#;

    #[test]
    fn a_good_file_parses_with_defaults() {
        let graph = parse(GOOD).expect("valid");
        assert_eq!(graph.domain.as_deref(), Some("test"));
        let stage = &graph.stages[0];
        assert_eq!(stage.restart, RestartPolicy::Always);
        assert_eq!(stage.rate_hz, Some(2.5));
        assert_eq!(stage.max_restarts, 5);
        assert_eq!(stage.health_timeout, Duration::from_millis(2000));
    }

    #[test]
    fn a_bridge_table_reaches_the_stage_as_toml_text() {
        let text = format!(
            "{GOOD}\n[stage.bridge]\nrobot = \"r1\"\n[[stage.bridge.out]]\nchannel = \"graph/delta\"\n"
        );
        let graph = parse(&text).expect("valid");
        let passed = &graph.stages[0].env[BRIDGE_CONFIG_ENV];
        let table: Table = passed.parse().expect("TOML text");
        assert_eq!(table["robot"].as_str(), Some("r1"));
        assert_eq!(table["out"][0]["channel"].as_str(), Some("graph/delta"));
        let error = parse(&GOOD.replace("rate_hz = 2.5", "rate_hz = 2.5\nbridge = 3"))
            .expect_err("not a table")
            .to_string();
        assert!(error.contains("stage `a`: key `bridge`"), "{error}");
    }

    #[test]
    fn a_heap_reservation_reaches_the_stage_in_its_environment() {
        let graph = parse(&GOOD.replace("rate_hz = 2.5", "rate_hz = 2.5\nheap_reserve_mib = 48"))
            .expect("valid");
        assert_eq!(graph.stages[0].env[HEAP_RESERVE_ENV], "48");
        assert!(
            !parse(GOOD).expect("valid").stages[0]
                .env
                .contains_key(HEAP_RESERVE_ENV)
        );
        for bad in ["0", "-1", "1.5", "\"big\"", "100000"] {
            let text = GOOD.replace("rate_hz = 2.5", &format!("heap_reserve_mib = {bad}"));
            let error = parse(&text).expect_err(bad).to_string();
            assert!(
                error.contains("stage `a`: key `heap_reserve_mib`"),
                "{bad}: {error}"
            );
        }
        let error = parse(&GOOD.replace("X = \"1\"", "CGFM_HEAP_RESERVE_MIB = \"8\""))
            .expect_err("set by the launcher")
            .to_string();
        assert!(error.contains("CGFM_HEAP_RESERVE_MIB"), "{error}");
    }

    #[test]
    fn every_refusal_names_file_stage_and_key() {
        let cases = [
            (
                GOOD.replace("rate_hz", "rate"),
                "stage `a`: unknown key `rate`",
            ),
            (GOOD.replace("2.5", "-1"), "stage `a`: key `rate_hz`"),
            (GOOD.replace("2.5", "\"fast\""), "stage `a`: key `rate_hz`"),
            (GOOD.replace("\"always\"", "\"sometimes\""), "key `restart`"),
            (
                GOOD.replace("/bin/sh", "/no/such/binary"),
                "stage `a`: key `command`",
            ),
            (GOOD.replace("domain", "domian"), "unknown key `domian`"),
            (
                format!("{GOOD}\n[[stage]]\nname = \"a\"\ncommand = \"/bin/sh\"\n"),
                "stage `a`: key `name`: duplicate",
            ),
            (GOOD.replace("X = \"1\"", "CGFM_STAGE = \"b\""), "key `env`"),
            (
                GOOD.replace("name = \"a\"", ""),
                "stage `#1`: missing key `name`",
            ),
            ("domain = \"x\"".to_owned(), "no `[[stage]]`"),
        ];
        for (text, expected) in cases {
            let error = parse(&text).expect_err(expected).to_string();
            assert!(error.starts_with("graph.toml: "), "{error}");
            assert!(error.contains(expected), "{error:?} lacks {expected:?}");
        }
    }
}
