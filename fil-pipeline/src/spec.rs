//! Pipeline files: TOML parsing, params, `${...}` interpolation and matrix expansion.
//!
//! A pipeline file holds a `[params]` table (optionally overlaid by a `params_file`) and stages
//! `[stages.NAME]`. Loading resolves every stage to plain strings: its argv, its deps and outs as
//! paths relative to the pipeline's folder, and the values of the params it reads.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Component, Path, PathBuf};

use crate::error::{Context, Result};
use crate::{bail, err};
use serde::Deserialize;

/// The interpolation name that expands to the path of the running `fil` binary.
pub const FIL_VAR: &str = "fil";

/// A loaded pipeline: every stage resolved, sorted by name.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The pipeline file as given.
    pub path: PathBuf,
    /// The folder every stage runs in and every relative path is relative to.
    pub dir: PathBuf,
    /// Resolved stages, sorted by name (matrix expansions as `NAME@var=value,...`).
    pub stages: Vec<Stage>,
    /// The file's `lock = "NAME.lock"`, relative to its folder: a lock shared with other
    /// pipelines that run the same stages (their entries are kept side by side).
    pub lock: Option<PathBuf>,
}

impl Pipeline {
    /// The lock file: the file's `lock` key, else beside the pipeline: `X.toml` -> `X.lock`.
    pub fn lock_path(&self) -> PathBuf {
        match &self.lock {
            Some(l) => self.dir.join(l),
            None => self.path.with_extension("lock"),
        }
    }

    /// The hash-cache sidecar beside the lock file: `X.lock` -> `X.hashes`.
    pub fn hash_cache_path(&self) -> PathBuf {
        self.lock_path().with_extension("hashes")
    }
}

/// One stage after interpolation and matrix expansion.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    /// Full name, e.g. `train` or `train@sensor=rgb`.
    pub name: String,
    /// The name of the `[stages.NAME]` table it came from.
    pub base: String,
    /// Optional one-line description.
    pub desc: Option<String>,
    /// The argv to execute (`${fil}` resolved to the running binary).
    pub cmd: Vec<String>,
    /// The argv as recorded in the lock (`${fil}` kept literally, so the lock does not depend on
    /// where the binary lives).
    pub cmd_record: Vec<String>,
    /// Dependencies: normalized paths relative to the pipeline folder (or absolute).
    pub deps: Vec<String>,
    /// Outputs: normalized paths relative to the pipeline folder (or absolute).
    pub outs: Vec<String>,
    /// Values of the params this stage reads: those listed in `params` plus those interpolated.
    pub params: BTreeMap<String, String>,
    /// The `fil` binary when the command runs it (`${fil}`): an implicit dep, so a new build of
    /// the toolkit reruns the stages it would compute differently.
    pub tool: Option<String>,
    /// CPUs a remote executor reserves for the stage (`cpus = 2`; `None`: its default, one).
    /// Not part of the cache key: resources do not change what a stage computes.
    pub cpus: Option<f64>,
    /// GPUs a remote executor reserves for the stage (`gpus = 1`; `None`: none).
    pub gpus: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPipeline {
    #[serde(default)]
    params: toml::Table,
    params_file: Option<String>,
    lock: Option<String>,
    #[serde(default)]
    stages: BTreeMap<String, RawStage>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStage {
    cmd: toml::Value,
    #[serde(default)]
    deps: Vec<String>,
    #[serde(default)]
    outs: Vec<String>,
    #[serde(default)]
    params: Vec<String>,
    #[serde(default)]
    matrix: toml::Table,
    desc: Option<String>,
    cpus: Option<f64>,
    gpus: Option<f64>,
}

/// Flat params: nested tables become dotted names (`[params.train] epochs = 3` -> `train.epochs`).
pub type Params = BTreeMap<String, toml::Value>;

/// Loads and resolves a pipeline file.
///
/// Param precedence, lowest first: `[params]`, the `params_file`, `--set key=value` (`sets`), and
/// `--seed` (`seed`, which defines the param `seed`). `fil` is the path substituted for `${fil}`.
pub fn load(path: &Path, sets: &[String], seed: Option<u64>, fil: &Path) -> Result<Pipeline> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read pipeline file {}", path.display()))?;
    parse(path, &text, sets, seed, fil)
}

/// Resolves pipeline text `text` read from `path` (see [`load`]).
pub fn parse(
    path: &Path,
    text: &str,
    sets: &[String],
    seed: Option<u64>,
    fil: &Path,
) -> Result<Pipeline> {
    let raw: RawPipeline = toml::from_str(text)
        .with_context(|| format!("invalid pipeline file {}", path.display()))?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };

    let mut params = Params::new();
    flatten("", &raw.params, &mut params);
    if let Some(file) = &raw.params_file {
        let file_path = dir.join(file);
        let text = std::fs::read_to_string(&file_path).with_context(|| {
            format!(
                "cannot read params_file {} named in {}",
                file_path.display(),
                path.display()
            )
        })?;
        let table: toml::Table = toml::from_str(&text)
            .with_context(|| format!("invalid params file {}", file_path.display()))?;
        flatten("", &table, &mut params);
    }
    for set in sets {
        let (key, value) = set
            .split_once('=')
            .ok_or_else(|| err!("--set {set:?}: expected KEY=VALUE"))?;
        let key = key.trim();
        if !params.contains_key(key) {
            bail!(
                "--set {key}: no such param in {} (known: {})",
                path.display(),
                known_list(params.keys())
            );
        }
        params.insert(key.to_string(), parse_set_value(value));
    }
    if let Some(seed) = seed {
        let seed =
            i64::try_from(seed).map_err(|_| err!("--seed {seed}: too large (max {})", i64::MAX))?;
        params.insert("seed".to_string(), toml::Value::Integer(seed));
    }
    if params.contains_key(FIL_VAR) {
        bail!(
            "{}: param name `{FIL_VAR}` is reserved for the path of the fil binary",
            path.display()
        );
    }

    let fil = fil.to_string_lossy().into_owned();
    let mut stages = Vec::new();
    for (base, raw_stage) in &raw.stages {
        let ctx = || format!("{}: stage `{base}`", path.display());
        check_name(base, "stage").with_context(ctx)?;
        let expanded = expand_stage(base, raw_stage, &params, &fil).with_context(ctx)?;
        stages.extend(expanded);
        if stages.len() > MAX_STAGES {
            bail!(
                "{}: the pipeline expands to more than {MAX_STAGES} stages (at stage `{base}`)",
                path.display()
            );
        }
    }
    stages.sort_by(|a, b| a.name.cmp(&b.name));
    for pair in stages.windows(2) {
        if pair[0].name == pair[1].name {
            bail!(
                "{}: two stages are both named `{}`",
                path.display(),
                pair[0].name
            );
        }
    }
    let lock = match raw.lock {
        None => None,
        Some(l) => {
            let lp = PathBuf::from(&l);
            if l.is_empty() || lp.extension().is_none_or(|e| e != "lock") || lp.is_absolute() {
                bail!(
                    "{}: lock = {l:?} must be a relative path ending in .lock",
                    path.display()
                );
            }
            Some(lp)
        }
    };
    Ok(Pipeline {
        path: path.to_path_buf(),
        dir,
        stages,
        lock,
    })
}

/// Parses the value of `--set key=value`: a TOML value when it is one (`3`, `0.5`, `true`,
/// `["rgb", "depth"]`), a plain string otherwise.
fn parse_set_value(value: &str) -> toml::Value {
    value
        .trim()
        .parse::<toml::Value>()
        .unwrap_or_else(|_| toml::Value::String(value.to_string()))
}

fn flatten(prefix: &str, table: &toml::Table, out: &mut Params) {
    for (key, value) in table {
        let name = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match value {
            toml::Value::Table(t) => flatten(&name, t, out),
            v => {
                out.insert(name, v.clone());
            }
        }
    }
}

fn known_list<'a>(keys: impl Iterator<Item = &'a String>) -> String {
    let keys: Vec<&str> = keys.map(String::as_str).collect();
    if keys.is_empty() {
        "none".to_string()
    } else {
        keys.join(", ")
    }
}

fn check_name(name: &str, what: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    if !ok {
        bail!("invalid {what} name {name:?}: use letters, digits, `_`, `-` and `.`");
    }
    Ok(())
}

/// Renders a scalar param for interpolation; `None` for arrays and tables.
pub fn render_scalar(value: &toml::Value) -> Option<String> {
    match value {
        toml::Value::String(s) => Some(s.clone()),
        toml::Value::Integer(i) => Some(i.to_string()),
        toml::Value::Float(_) | toml::Value::Datetime(_) => Some(value.to_string()),
        toml::Value::Boolean(b) => Some(b.to_string()),
        toml::Value::Array(_) | toml::Value::Table(_) => None,
    }
}

/// Renders any param value as recorded in the lock (scalars as interpolated, arrays as TOML).
fn render_record(value: &toml::Value) -> String {
    render_scalar(value).unwrap_or_else(|| value.to_string())
}

/// The items of an array param, each rendered as a scalar.
fn array_items(name: &str, value: &toml::Value) -> Result<Option<Vec<String>>> {
    let toml::Value::Array(items) = value else {
        return Ok(None);
    };
    items
        .iter()
        .map(|v| {
            render_scalar(v).ok_or_else(|| err!("param `{name}`: array items must be scalars"))
        })
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

/// Most combinations one stage's matrix may expand to.
pub const MAX_MATRIX: usize = 10_000;
/// Most stages a pipeline may expand to, matrices included.
pub const MAX_STAGES: usize = 50_000;

/// One matrix combination: variable name -> value.
type Combo = BTreeMap<String, String>;

fn expand_stage(base: &str, raw: &RawStage, params: &Params, fil: &str) -> Result<Vec<Stage>> {
    let cmd_items: Vec<String> = match &raw.cmd {
        toml::Value::Array(items) => items
            .iter()
            .map(|v| match v {
                toml::Value::String(s) => Ok(s.clone()),
                other => render_scalar(other).ok_or_else(|| err!("cmd items must be strings")),
            })
            .collect::<Result<_>>()?,
        toml::Value::String(_) => bail!(
            "cmd must be an argv array, e.g. cmd = [\"cp\", \"a\", \"b\"]; \
             for a shell line use cmd = [\"sh\", \"-c\", \"...\"]"
        ),
        _ => bail!("cmd must be an argv array of strings"),
    };
    if cmd_items.is_empty() {
        bail!("cmd is empty");
    }
    for (what, value) in [("cpus", raw.cpus), ("gpus", raw.gpus)] {
        if let Some(v) = value {
            if !(v.is_finite() && v >= 0.0) {
                bail!("{what} = {v}: expected a number of at least 0");
            }
        }
    }
    for name in &raw.params {
        if !params.contains_key(name) {
            bail!(
                "reads unknown param `{name}` (known: {})",
                known_list(params.keys())
            );
        }
    }

    // Matrix variables, each with its list of values, in name order.
    let mut vars: Vec<(String, Vec<String>)> = Vec::new();
    for (var, values) in &raw.matrix {
        check_name(var, "matrix variable")?;
        if var == FIL_VAR || params.contains_key(var) {
            bail!("matrix variable `{var}` shadows a param of the same name");
        }
        let list = match values {
            toml::Value::Array(_) => array_items(var, values)?.unwrap_or_default(),
            toml::Value::String(s) => {
                let name = whole_reference(s)
                    .ok_or_else(|| err!("matrix `{var}`: expected an array or \"${{param}}\""))?;
                let value = params
                    .get(name)
                    .ok_or_else(|| err!("matrix `{var}`: unknown param `{name}`"))?;
                array_items(name, value)?.ok_or_else(|| {
                    err!(
                        "matrix `{var}`: param `{name}` is not an array (it is {value}; on the command \
                         line an array is --set '{name}=[0, 1, 2]')"
                    )
                })?
            }
            _ => bail!("matrix `{var}`: expected an array of values"),
        };
        if list.is_empty() {
            bail!("matrix variable `{var}` has no values");
        }
        let unique: BTreeSet<&String> = list.iter().collect();
        if unique.len() != list.len() {
            bail!("matrix variable `{var}` lists a value twice");
        }
        vars.push((var.clone(), list));
    }

    let size = vars
        .iter()
        .try_fold(1usize, |n, (_, v)| n.checked_mul(v.len()))
        .filter(|n| *n <= MAX_MATRIX);
    if size.is_none() {
        bail!(
            "its matrix has more than {MAX_MATRIX} combinations ({}): split the stage",
            vars.iter()
                .map(|(k, v)| format!("{k}: {}", v.len()))
                .collect::<Vec<_>>()
                .join(" x ")
        );
    }
    let mut combos: Vec<Combo> = vec![Combo::new()];
    for (var, values) in &vars {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.insert(var.clone(), v.clone());
                    c
                })
            })
            .collect();
    }

    combos
        .into_iter()
        .map(|combo| {
            let name = if combo.is_empty() {
                base.to_string()
            } else {
                let parts: Vec<String> = combo.iter().map(|(k, v)| format!("{k}={v}")).collect();
                format!("{base}@{}", parts.join(","))
            };
            resolve_stage(base, name, raw, &cmd_items, params, &combo, fil)
        })
        .collect()
}

fn resolve_stage(
    base: &str,
    name: String,
    raw: &RawStage,
    cmd_items: &[String],
    params: &Params,
    combo: &Combo,
    fil: &str,
) -> Result<Stage> {
    let mut used = BTreeSet::new();
    let scope = Scope {
        params,
        combo,
        fil: Some(fil),
    };
    let record_scope = Scope {
        params,
        combo,
        fil: None,
    };
    let cmd = expand_list(cmd_items, &scope, &mut used).context("in cmd")?;
    let cmd_record = expand_list(cmd_items, &record_scope, &mut used).context("in cmd")?;
    let deps = expand_list(&raw.deps, &scope, &mut used)
        .context("in deps")?
        .iter()
        .map(|p| normalize(p))
        .collect::<Result<Vec<_>>>()
        .context("in deps")?;
    let outs = expand_list(&raw.outs, &scope, &mut used)
        .context("in outs")?
        .iter()
        .map(|p| normalize(p))
        .collect::<Result<Vec<_>>>()
        .context("in outs")?;
    let deps = dedup_sorted(deps);
    let outs_sorted = dedup_sorted(outs.clone());
    if outs_sorted.len() != outs.len() {
        bail!("stage `{name}` lists an out twice");
    }
    used.extend(raw.params.iter().cloned());
    let mut read = BTreeMap::new();
    for p in used {
        if let Some(v) = params.get(&p) {
            read.insert(p, render_record(v));
        }
    }
    let tool = cmd_record
        .iter()
        .any(|a| a.contains("${fil}"))
        .then(|| fil.to_string());
    Ok(Stage {
        name,
        base: base.to_string(),
        desc: raw.desc.clone(),
        cmd,
        cmd_record,
        deps,
        outs: outs_sorted,
        params: read,
        tool,
        cpus: raw.cpus,
        gpus: raw.gpus,
    })
}

fn dedup_sorted(mut v: Vec<String>) -> Vec<String> {
    v.sort();
    v.dedup();
    v
}

/// What `${name}` may refer to while resolving one stage.
struct Scope<'a> {
    params: &'a Params,
    combo: &'a Combo,
    /// The fil binary; `None` keeps `${fil}` literally (for the lock record).
    fil: Option<&'a str>,
}

enum Resolved {
    Scalar(String),
    List(Vec<String>),
}

impl Scope<'_> {
    fn lookup(&self, name: &str, used: &mut BTreeSet<String>) -> Result<Resolved> {
        if name == FIL_VAR {
            return Ok(Resolved::Scalar(
                self.fil
                    .map_or_else(|| "${fil}".to_string(), str::to_string),
            ));
        }
        if let Some(v) = self.combo.get(name) {
            return Ok(Resolved::Scalar(v.clone()));
        }
        if let Some(v) = self.params.get(name) {
            used.insert(name.to_string());
            if let Some(s) = render_scalar(v) {
                return Ok(Resolved::Scalar(s));
            }
            if let Some(items) = array_items(name, v)? {
                return Ok(Resolved::List(items));
            }
            bail!("param `{name}` is a table, not a value");
        }
        let mut known: Vec<&String> = self.params.keys().chain(self.combo.keys()).collect();
        known.sort();
        bail!(
            "unknown param `${{{name}}}` (known: {}{FIL_VAR})",
            known.iter().map(|k| format!("{k}, ")).collect::<String>()
        )
    }
}

/// `Some(name)` when `s` is exactly `${name}`.
fn whole_reference(s: &str) -> Option<&str> {
    let inner = s.strip_prefix("${")?.strip_suffix('}')?;
    (!inner.is_empty() && !inner.contains(['{', '}', '$'])).then_some(inner)
}

/// Interpolates a list: an item that is exactly `${p}` with `p` an array param splices one item per
/// element; an item that names one array param inside longer text (`logs/w${worlds}.mcap`) expands
/// once per element, in order; every other item interpolates to one string.
fn expand_list(
    items: &[String],
    scope: &Scope,
    used: &mut BTreeSet<String>,
) -> Result<Vec<String>> {
    let mut out = Vec::with_capacity(items.len());
    for item in items {
        if let Some(name) = whole_reference(item) {
            match scope.lookup(name, used)? {
                Resolved::Scalar(s) => out.push(s),
                Resolved::List(list) => out.extend(list),
            }
        } else {
            let lists: BTreeSet<&str> = references(item)
                .into_iter()
                .filter(|n| {
                    n != &FIL_VAR
                        && !scope.combo.contains_key(*n)
                        && scope.params.get(*n).is_some_and(|v| v.is_array())
                })
                .collect();
            match lists.len() {
                0 => out.push(interpolate(item, scope, used)?),
                1 => {
                    let name = lists.into_iter().next().unwrap_or_default();
                    let Resolved::List(values) = scope.lookup(name, used)? else {
                        bail!("param `{name}` changed kind while expanding {item:?}");
                    };
                    for v in values {
                        out.push(interpolate_bound(item, scope, used, Some((name, &v)))?);
                    }
                }
                _ => bail!(
                    "{item:?} names several array params ({}): an item may expand over one",
                    lists.into_iter().collect::<Vec<_>>().join(", ")
                ),
            }
        }
    }
    Ok(out)
}

/// The names of the `${name}` references in `s` (`$${` is an escape, not a reference).
fn references(s: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = s;
    while let Some(pos) = rest.find('$') {
        let after = &rest[pos..];
        if let Some(tail) = after.strip_prefix("$${") {
            rest = tail;
        } else if let Some(tail) = after.strip_prefix("${") {
            match tail.find('}') {
                Some(end) => {
                    out.push(&tail[..end]);
                    rest = &tail[end + 1..];
                }
                None => break,
            }
        } else {
            rest = &after[1..];
        }
    }
    out
}

/// Replaces every `${name}` in `s`; `$${` stands for a literal `${`. A lone `$` is kept as is, so
/// shell snippets like `sh -c 'cat "$1"'` need no escaping.
fn interpolate(s: &str, scope: &Scope, used: &mut BTreeSet<String>) -> Result<String> {
    interpolate_bound(s, scope, used, None)
}

/// [`interpolate`], with `bound = (name, value)` standing for one element of the array param
/// `name`.
fn interpolate_bound(
    s: &str,
    scope: &Scope,
    used: &mut BTreeSet<String>,
    bound: Option<(&str, &str)>,
) -> Result<String> {
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(pos) = rest.find('$') {
        out.push_str(&rest[..pos]);
        let after = &rest[pos..];
        if let Some(tail) = after.strip_prefix("$${") {
            out.push_str("${");
            rest = tail;
        } else if let Some(tail) = after.strip_prefix("${") {
            let end = tail
                .find('}')
                .ok_or_else(|| err!("unterminated `${{` in {s:?}"))?;
            let name = &tail[..end];
            if let Some((_, v)) = bound.filter(|(b, _)| *b == name) {
                out.push_str(v);
                rest = &tail[end + 1..];
                continue;
            }
            match scope.lookup(name, used)? {
                Resolved::Scalar(v) => out.push_str(&v),
                Resolved::List(_) => bail!(
                    "param `{name}` is an array: use it as a whole item \"${{{name}}}\", inside a list item (one item per element) or as a matrix"
                ),
            }
            rest = &tail[end + 1..];
        } else {
            out.push('$');
            rest = &after[1..];
        }
    }
    out.push_str(rest);
    Ok(out)
}

/// Normalizes a path lexically: drops `.`, folds `a/..`, joins with `/`, strips a trailing `/`.
pub fn normalize(p: &str) -> Result<String> {
    let mut parts: Vec<String> = Vec::new();
    let mut absolute = false;
    for comp in Path::new(p).components() {
        match comp {
            Component::Prefix(pre) => parts.push(pre.as_os_str().to_string_lossy().into_owned()),
            Component::RootDir => absolute = true,
            Component::CurDir => {}
            Component::ParentDir => match parts.last() {
                Some(last) if last != ".." => {
                    parts.pop();
                }
                _ if absolute => {}
                _ => parts.push("..".to_string()),
            },
            Component::Normal(s) => parts.push(s.to_string_lossy().into_owned()),
        }
    }
    let joined = parts.join("/");
    let path = if absolute {
        format!("/{joined}")
    } else {
        joined
    };
    if path.is_empty() {
        bail!("empty path {p:?} (use a file or folder name)");
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_str(text: &str) -> Result<Pipeline> {
        parse(
            Path::new("/tmp/p/x.toml"),
            text,
            &[],
            None,
            Path::new("/bin/fil"),
        )
    }

    #[test]
    fn interpolates_params_matrix_and_fil() {
        let p = parse_str(
            r#"
            [params]
            epochs = 3
            lr = 0.5
            unused = "u"
            [params.data]
            size = 10
            [stages.train]
            cmd = ["${fil}", "train", "--epochs", "${epochs}", "--lr=${lr}", "--n", "${data.size}", "$${x} $1"]
            deps = ["./data/${sensor}.parquet"]
            outs = ["models/../models/${sensor}.st"]
            matrix = { sensor = ["rgb", "depth"] }
            "#,
        )
        .unwrap();
        let names: Vec<&str> = p.stages.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["train@sensor=depth", "train@sensor=rgb"]);
        let s = &p.stages[1];
        assert_eq!(
            s.cmd,
            ["/bin/fil", "train", "--epochs", "3", "--lr=0.5", "--n", "10", "${x} $1"]
        );
        assert_eq!(s.cmd_record[0], "${fil}");
        assert_eq!(s.deps, ["data/rgb.parquet"]);
        assert_eq!(s.outs, ["models/rgb.st"]);
        let read: Vec<&str> = s.params.keys().map(String::as_str).collect();
        assert_eq!(read, ["data.size", "epochs", "lr"]);
    }

    #[test]
    fn huge_matrices_and_pipelines_are_refused_before_expanding() {
        // 200^3 = 8 million combinations: refused from the sizes alone, naming them.
        let values: Vec<String> = (0..200).map(|i| format!("\"{i}\"")).collect();
        let list = values.join(", ");
        let text = format!(
            "[stages.big]\ncmd = [\"echo\"]\nmatrix = {{ a = [{list}], b = [{list}], c = [{list}] }}\n"
        );
        let e = format!("{:#}", parse_str(&text).unwrap_err());
        assert!(
            e.contains("more than 10000 combinations") && e.contains("a: 200 x b: 200 x c: 200"),
            "{e}"
        );
        // Many stages that are each small still add up: 6 x 10,000 > the pipeline limit.
        let big: Vec<String> = (0..100).map(|i| format!("\"{i}\"")).collect();
        let big = big.join(", ");
        let mut text = String::new();
        for s in 0..6 {
            text.push_str(&format!(
                "[stages.s{s}]\ncmd = [\"echo\"]\nmatrix = {{ a = [{big}], b = [{big}] }}\n"
            ));
        }
        let e = format!("{:#}", parse_str(&text).unwrap_err());
        assert!(e.contains("more than 50000 stages"), "{e}");
    }

    #[test]
    fn matrix_is_a_cartesian_product_and_may_name_an_array_param() {
        let p = parse_str(
            r#"
            [params]
            sensors = ["rgb", "depth", "semantic"]
            [stages.eval]
            cmd = ["echo", "${sensor}", "${weather}"]
            matrix = { sensor = "${sensors}", weather = ["clear", "rain"] }
            "#,
        )
        .unwrap();
        assert_eq!(p.stages.len(), 6);
        assert!(p
            .stages
            .iter()
            .any(|s| s.name == "eval@sensor=semantic,weather=rain"
                && s.cmd == ["echo", "semantic", "rain"]));
        // A list given as a plain string (as `--set seeds=0,1` makes it) says how to write an array.
        let e = parse_str(
            r#"
            [params]
            seeds = "0,1"
            [stages.eval]
            cmd = ["echo", "${s}"]
            matrix = { s = "${seeds}" }
            "#,
        )
        .unwrap_err();
        let e = format!("{e:#}");
        assert!(
            e.contains("param `seeds` is not an array") && e.contains("--set 'seeds=[0, 1, 2]'"),
            "{e}"
        );
    }

    #[test]
    fn array_param_splices_as_a_whole_item() {
        let p = parse_str(
            r#"
            [params]
            ups = ["a.st", "b.st"]
            [stages.fuse]
            cmd = ["cat", "${ups}"]
            deps = ["${ups}"]
            "#,
        )
        .unwrap();
        assert_eq!(p.stages[0].cmd, ["cat", "a.st", "b.st"]);
        assert_eq!(p.stages[0].deps, ["a.st", "b.st"]);
        assert_eq!(p.stages[0].params["ups"], "[\"a.st\", \"b.st\"]");
        // Inside a longer item, the item expands once per element.
        let p = parse_str(
            "[params]\nups = [\"a\", \"b\"]\nn = 1\n[stages.s]\ncmd = [\"cat\", \"x/${ups}-${n}.st\"]\n",
        )
        .unwrap();
        assert_eq!(p.stages[0].cmd, ["cat", "x/a-1.st", "x/b-1.st"]);
        let err = parse_str(
            "[params]\nups = [\"a\"]\nvs = [\"b\"]\n[stages.s]\ncmd = [\"${ups}${vs}\"]\n",
        )
        .unwrap_err();
        assert!(
            format!("{err:#}").contains("several array params"),
            "{err:#}"
        );
    }

    #[test]
    fn unknown_params_and_bad_cmds_are_errors() {
        let err = parse_str("[stages.s]\ncmd = [\"echo\", \"${nope}\"]\n").unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains("unknown param `${nope}`") && msg.contains("stage `s`"),
            "{msg}"
        );
        let err = parse_str("[stages.s]\ncmd = \"echo hi\"\n").unwrap_err();
        assert!(format!("{err:#}").contains("argv array"));
        let err = parse_str("[stages.s]\ncmd = [\"echo\"]\nparams = [\"zz\"]\n").unwrap_err();
        assert!(format!("{err:#}").contains("unknown param `zz`"));
        let err = parse_str("[stages.s]\ncmd = [\"echo\"]\ndep = [\"a\"]\n").unwrap_err();
        assert!(format!("{err:#}").contains("unknown field"), "{err:#}");
        let err = parse_str("[stages.s]\ncmd = [\"echo ${x\"]\n").unwrap_err();
        assert!(format!("{err:#}").contains("unterminated"));
    }

    #[test]
    fn set_and_seed_override_params() {
        let text = "[params]\nn = 1\nname = \"a\"\n[stages.s]\ncmd = [\"echo\", \"${n}\", \"${name}\", \"${seed}\"]\n";
        let sets = ["n=5".to_string(), "name=b c".to_string()];
        let p = parse(Path::new("x.toml"), text, &sets, Some(7), Path::new("fil")).unwrap();
        assert_eq!(p.stages[0].cmd, ["echo", "5", "b c", "7"]);
        assert_eq!(p.dir, Path::new("."));
        let bad = ["m=1".to_string()];
        let err = parse(Path::new("x.toml"), text, &bad, Some(7), Path::new("fil")).unwrap_err();
        assert!(format!("{err:#}").contains("no such param"));
    }

    #[test]
    fn params_file_overlays_inline_params() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("p.toml"), "n = 2\n").unwrap();
        let path = dir.path().join("x.toml");
        let text =
            "params_file = \"p.toml\"\n[params]\nn = 1\n[stages.s]\ncmd = [\"echo\", \"${n}\"]\n";
        let p = parse(&path, text, &[], None, Path::new("fil")).unwrap();
        assert_eq!(p.stages[0].cmd, ["echo", "2"]);
    }

    #[test]
    fn cpus_and_gpus_are_optional_non_negative_numbers() {
        let p = parse_str(
            r#"
            [stages.a]
            cmd = ["true"]
            cpus = 2
            gpus = 0.5
            [stages.b]
            cmd = ["true"]
            "#,
        )
        .unwrap();
        assert_eq!((p.stages[0].cpus, p.stages[0].gpus), (Some(2.0), Some(0.5)));
        assert_eq!((p.stages[1].cpus, p.stages[1].gpus), (None, None));
        let err = parse_str("[stages.a]\ncmd = [\"true\"]\ncpus = -1\n").unwrap_err();
        assert!(format!("{err:#}").contains("cpus = -1"), "{err:#}");
        assert!(parse_str("[stages.a]\ncmd = [\"true\"]\ngpus = \"1\"\n").is_err());
    }

    #[test]
    fn normalizes_paths() {
        assert_eq!(normalize("./a/b/../c/").unwrap(), "a/c");
        assert_eq!(normalize("../x").unwrap(), "../x");
        assert_eq!(normalize("/abs/./y").unwrap(), "/abs/y");
        assert!(normalize("./").is_err());
    }
}
