//! The configuration reference (docs/config.md) repeats the defaults and the declarations:
//! check every row against `Config::default()` and `Config::preset("paper")`, its unit, valid
//! range and batch agreement against the key's declaration (`config::settings`), and that
//! every key is listed.

use finstab_core::Config;
use serde_json::Value;

fn flatten(v: &Value, prefix: &str, out: &mut Vec<(String, Value)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(x, &key, out);
            }
        }
        _ => out.push((prefix.to_string(), v.clone())),
    }
}

#[test]
fn config_reference_matches_the_defaults() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/config.md")).unwrap();
    let mut rows = std::collections::HashMap::new();
    for line in text.lines().filter(|l| l.starts_with("| `")) {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let key = cells[1].trim_matches('`').to_string();
        rows.insert(key.clone(), (cells[2].to_string(), cells[3].to_string()));
        let Some(decl) = finstab_core::config::setting(&key) else {
            continue;
        };
        assert_eq!(cells[4], decl.unit, "unit of `{key}`");
        if let Some(range) = decl.range_text() {
            let range = range.trim_end_matches(&format!(" {}", decl.unit));
            assert!(
                cells[5].starts_with(range),
                "valid range of `{key}`: the docs say {:?}, the declaration {range:?}",
                cells[5]
            );
        }
        let batch = if decl.shared { "shared" } else { "" };
        assert_eq!(cells[6], batch, "batch agreement of `{key}`");
    }
    let mut realistic = Vec::new();
    flatten(&Config::default().to_value(), "", &mut realistic);
    let mut paper = Vec::new();
    flatten(&Config::preset("paper").unwrap().to_value(), "", &mut paper);
    for ((key, r), (_, p)) in realistic.iter().zip(&paper) {
        let (dr, dp) = rows
            .get(key)
            .unwrap_or_else(|| panic!("docs/config.md lacks `{key}`"));
        let parse = |cell: &str| -> Value { serde_json::from_str(cell.trim_matches('`')).unwrap() };
        assert_eq!(&parse(dr), r, "realistic default of `{key}`");
        if key == "obstacles.schedule" {
            continue; // described below the table
        }
        let want_p = if dp.is_empty() { r.clone() } else { parse(dp) };
        assert_eq!(&want_p, p, "paper value of `{key}`");
    }
    assert_eq!(
        rows.len(),
        realistic.len(),
        "docs/config.md lists keys that do not exist"
    );
}
