//! `AggSpec` names: printing, parsing, round trips and errors that list the valid forms.

use proptest::prelude::*;
use quat_agg::{AggError, AggSpec, DropFraction, InlierThreshold, Weighting};

#[test]
fn names_are_those_of_the_reports() {
    let printed: Vec<String> = AggSpec::paper_set()
        .iter()
        .map(ToString::to_string)
        .collect();
    assert_eq!(
        printed,
        [
            "naive",
            "markley",
            "markley-norm",
            "markley-segm",
            "pruned(0.5)",
            "pruned(0.75)",
            "pruned(0.85)",
            "pruned(0.9)",
            "pruned(0.95)",
            "single",
            "ransac(0.1)",
            "ransac(0.2)",
            "ransac(0.3)",
            "ransac(0.4)",
            "wransac(0.1)",
            "wransac(0.2)",
            "wransac(0.3)",
            "wransac(0.4)",
        ]
    );
    for (spec, name) in AggSpec::paper_set().iter().zip(&printed) {
        assert_eq!(&name.parse::<AggSpec>().unwrap(), spec);
    }
    assert_eq!(
        " markley-segm ".parse::<AggSpec>().unwrap(),
        AggSpec::Markley(Weighting::Segmentation)
    );
    assert_eq!(
        "pruned( 0.25 )".parse::<AggSpec>().unwrap(),
        AggSpec::Pruned(DropFraction::new(0.25).unwrap())
    );
}

#[test]
fn bad_names_are_errors_that_list_the_valid_forms() {
    for bad in [
        "",
        "markley-foo",
        "pruned(1)",
        "pruned(-0.1)",
        "pruned(abc)",
        "pruned(0.5",
        "ransac(0)",
        "ransac(-0.2)",
        "ransac(4)",
        "wransac(nan)",
        "median(0.5)",
        "single()",
    ] {
        let error = bad.parse::<AggSpec>().unwrap_err();
        let message = error.to_string();
        assert!(matches!(error, AggError::InvalidSpec { .. }), "{bad}");
        assert!(message.contains(&format!("`{bad}`")), "{message}");
        assert!(
            message.contains("naive, markley, markley-norm, markley-segm, pruned(λ)"),
            "{message}"
        );
        assert!(message.contains("wransac(t)"), "{message}");
    }
}

#[test]
fn parameters_are_checked_at_construction() {
    assert!(DropFraction::new(0.0).is_ok());
    assert_eq!(
        DropFraction::new(1.0),
        Err(AggError::InvalidDropFraction { value: 1.0 })
    );
    assert!(DropFraction::new(f32::NAN).is_err());
    assert!(InlierThreshold::from_rad(std::f32::consts::PI).is_ok());
    assert!(InlierThreshold::from_rad(0.0).is_err());
    assert!(InlierThreshold::from_rad(f32::INFINITY).is_err());
}

proptest! {
    #[test]
    fn parameters_round_trip(lambda in 0.0_f32..1.0, t in 1e-6_f32..std::f32::consts::PI) {
        for spec in [
            AggSpec::Pruned(DropFraction::new(lambda).unwrap()),
            AggSpec::Ransac(InlierThreshold::from_rad(t).unwrap()),
            AggSpec::WeightedRansac(InlierThreshold::from_rad(t).unwrap()),
        ] {
            prop_assert_eq!(spec.to_string().parse::<AggSpec>().unwrap(), spec);
        }
    }
}

#[test]
fn aggregation_lists_split_outside_parentheses() {
    let specs = AggSpec::parse_list("markley, pruned(0.75),wransac(0.2)").unwrap();
    let names: Vec<String> = specs.iter().map(ToString::to_string).collect();
    assert_eq!(names, ["markley", "pruned(0.75)", "wransac(0.2)"]);
    assert_eq!(AggSpec::parse_list("all").unwrap(), AggSpec::paper_set());
    assert!(AggSpec::parse_list("markley,bogus").is_err());
    assert!(AggSpec::parse_list(" , ").is_err());
}
