//! Which method a fit runs when the command line does not say.
//!
//! People bring their own photos to this tool because they are cluttered (tourists, cars,
//! passers-by), so a fit of `--data` runs the full method, `prisplat`, with the harmonizer
//! shipped in the binary; on clean captures it costs no more than the bounds of issue 41
//! (docs/results.md, "The robust default on clean captures"). The built-in demo scene keeps
//! its preset's method, and a preset or `--set` that names `stages.method` is obeyed.

use crate::train::stages::Method;

/// The method for a fit of `data` (`true`: a scene folder; `false`: the built-in scene) with
/// a preset whose TOML text is `preset` (`None`: built-in defaults), when `--method` is not
/// given: `Some(Method::Prisplat)` for a scene folder whose preset leaves `stages.method`
/// unset, `None` (keep the configuration's own) otherwise. A preset that does not parse
/// returns `None`: its loader reports the error.
pub fn default_method(data: bool, preset: Option<&str>) -> Option<Method> {
    if !data {
        return None;
    }
    let names_method = match preset {
        None => false,
        Some(text) => match toml::from_str::<toml::Table>(text) {
            Ok(table) => table
                .get("stages")
                .and_then(|s| s.as_table())
                .is_some_and(|s| s.contains_key("method")),
            Err(_) => return None,
        },
    };
    (!names_method).then_some(Method::Prisplat)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scene_folder_gets_prisplat_unless_its_preset_names_a_method() {
        assert_eq!(default_method(true, None), Some(Method::Prisplat));
        let fast = "[schedule]\niterations = 1000\n";
        assert_eq!(default_method(true, Some(fast)), Some(Method::Prisplat));
        let bench = "[stages]\nmethod = \"vanilla\"\nmask_start = 17\n";
        assert_eq!(default_method(true, Some(bench)), None);
        let other_stage_keys = "[stages]\nmask_start = 17\n";
        assert_eq!(
            default_method(true, Some(other_stage_keys)),
            Some(Method::Prisplat)
        );
        assert_eq!(default_method(false, None), None, "the demo keeps its own");
        assert_eq!(default_method(false, Some(fast)), None);
        assert_eq!(default_method(true, Some("not = = toml")), None);
    }

    #[test]
    fn the_shipped_presets_leave_the_method_to_the_default_except_the_benchmarks() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/configs");
        for (preset, expected) in [
            ("cpu.toml", Some(Method::Prisplat)),
            ("fast.toml", Some(Method::Prisplat)),
            ("dense.toml", Some(Method::Prisplat)),
            ("auto.toml", Some(Method::Prisplat)),
            ("paper.toml", Some(Method::Prisplat)),
            ("bench.toml", None),
            ("bench-auto.toml", None),
        ] {
            let text = std::fs::read_to_string(format!("{dir}/{preset}")).unwrap();
            assert_eq!(default_method(true, Some(&text)), expected, "{preset}");
        }
    }
}
