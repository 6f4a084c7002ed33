//! Parameter files: the shipped defaults, layering, and refusal of bad input naming the field.

use model::params::{LoadError, ParamError, Params};

const SHIPPED: &str = include_str!("../../../config/params.toml");

#[test]
fn shipped_file_equals_the_built_in_defaults() {
    assert_eq!(Params::from_toml_str(SHIPPED).unwrap(), Params::default());
}

#[test]
fn round_trip_through_toml() {
    let p = Params {
        mass: 0.5,
        ..Params::default()
    };
    assert_eq!(Params::from_toml_str(&p.to_toml_string()).unwrap(), p);
}

#[test]
fn vehicle_layer_overrides_fleet_layer() {
    let vehicle_type = "inertia_zz = 0.0025\n";
    let vehicle = "mass = 0.45\n";
    let p = Params::from_toml_layers(&[
        ("fleet", SHIPPED),
        ("type", vehicle_type),
        ("quad2", vehicle),
    ])
    .unwrap();
    assert_eq!(p.mass, 0.45);
    assert_eq!(p.inertia_zz, 0.0025);
    assert_eq!(p.arm_length, Params::default().arm_length);
}

fn message(err: LoadError) -> String {
    err.to_string()
}

#[test]
fn negative_mass_is_rejected_naming_the_field() {
    let err =
        Params::from_toml_layers(&[("fleet", SHIPPED), ("quad1", "mass = -0.4\n")]).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::Invalid(ParamError::OutOfRange { field: "mass", .. })
        ),
        "{err:?}"
    );
    assert!(message(err).contains("mass"));
}

#[test]
fn misspelt_key_is_rejected_naming_key_and_layer() {
    let err =
        Params::from_toml_layers(&[("fleet", SHIPPED), ("quad1", "masss = 0.4\n")]).unwrap_err();
    let text = message(err);
    assert!(text.contains("masss") && text.contains("quad1"), "{text}");
}

#[test]
fn nan_is_rejected_naming_the_field() {
    let text = SHIPPED.replace("drag_constant = 3.3691e-7", "drag_constant = nan");
    let err = Params::from_toml_str(&text).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::Invalid(ParamError::NotFinite {
                field: "drag_constant",
                ..
            })
        ),
        "{err:?}"
    );
}

#[test]
fn missing_key_is_rejected_naming_the_field() {
    let text: String = SHIPPED
        .lines()
        .filter(|l| !l.starts_with("arm_length"))
        .collect::<Vec<_>>()
        .join("\n");
    let text = message(Params::from_toml_str(&text).unwrap_err());
    assert!(text.contains("arm_length"), "{text}");
}

#[test]
fn wrong_type_is_rejected_naming_the_field() {
    let text = SHIPPED.replace("gravity = 9.81", "gravity = \"9.81\"");
    let text = message(Params::from_toml_str(&text).unwrap_err());
    assert!(text.contains("gravity"), "{text}");
}

#[test]
fn unreadable_file_names_the_path() {
    let err = Params::from_files(&["/nonexistent/params.toml"]).unwrap_err();
    assert!(message(err).contains("/nonexistent/params.toml"));
}
