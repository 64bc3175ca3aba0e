//! `KEY=VALUE` command-line overrides of environment parameters.

use anyhow::{Context, bail};
use serde_json::{Map, Value};

/// Parses `KEY=VALUE` pairs into a parameter table. A value that parses as JSON (a number, a
/// boolean, a quoted string, an array) keeps its type; anything else is taken as a string.
pub fn parse_params(pairs: &[String]) -> anyhow::Result<Map<String, Value>> {
    let mut params = Map::new();
    for pair in pairs {
        let (key, value) = pair
            .split_once('=')
            .with_context(|| format!("--param `{pair}`: expected KEY=VALUE"))?;
        let key = key.trim();
        if key.is_empty() {
            bail!("--param `{pair}`: the key is empty");
        }
        let value = serde_json::from_str(value.trim())
            .unwrap_or_else(|_| Value::String(value.trim().to_string()));
        params.insert(key.to_string(), value);
    }
    Ok(params)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_keep_their_json_types() {
        let params = parse_params(&["n_agents=5".into(), "game=climbing".into(), "w=0.5".into()])
            .expect("valid pairs");
        assert_eq!(params["n_agents"], Value::from(5));
        assert_eq!(params["game"], Value::from("climbing"));
        assert_eq!(params["w"], Value::from(0.5));
        assert!(parse_params(&["novalue".into()]).is_err());
        assert!(parse_params(&["=3".into()]).is_err());
    }
}
