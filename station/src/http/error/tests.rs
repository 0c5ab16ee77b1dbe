use super::field_of;

#[test]
fn serde_messages_name_their_field() {
    let cases = [
        (
            "Failed to deserialize the JSON body into the target type: steps[0].speed_m_min: invalid type: string \"x\", expected f64 at line 1 column 9",
            "steps[0].speed_m_min",
        ),
        (
            "Failed to deserialize the JSON body into the target type: missing field `velocity_m_min` at line 1 column 2",
            "velocity_m_min",
        ),
        (
            "Failed to deserialize the JSON body into the target type: steps[1]: missing field `to_m` at line 1 column 2",
            "steps[1].to_m",
        ),
        ("Failed to deserialize the JSON body into the target type: expected value at line 1", "body"),
        (
            "Failed to deserialize the JSON body into the target type: x: unknown field `x`, expected `reason` at line 1 column 4",
            "x",
        ),
        (
            "Failed to deserialize the JSON body into the target type: steps[0].x: unknown field `x`, expected `to_m` at line 1 column 4",
            "steps[0].x",
        ),
    ];
    for (text, field) in cases {
        assert_eq!(field_of(text).0, field, "{text}");
    }
}

/// Issue 25: serde's wording (Rust's types, the field said twice, backticks) stays out of
/// the 422s: one sentence naming the field, what is allowed and what came.
#[test]
fn serde_messages_are_said_in_plain_words() {
    let prefix = "Failed to deserialize the JSON body into the target type: ";
    let cases = [
        (
            "steps[0].speed_m_min: invalid type: string \"x\", expected f64 at line 1 column 9",
            "steps[0].speed_m_min: expected a number, not the text \"x\"",
        ),
        (
            "missing field `velocity_m_min` at line 1 column 2",
            "velocity_m_min: expected a value (it is required)",
        ),
        (
            "sections[1].colour: unknown field `colour`, expected one of `length_m`, `diameter_mm` at line 1 column 9",
            "sections[1].colour: expected no such field (the fields here: length_m, diameter_mm)",
        ),
        (
            "steps[0]: unknown variant `fly`, expected one of `advance`, `clean` at line 1 column 20",
            "steps[0]: expected one of advance, clean (not fly)",
        ),
        (
            "hold_s: invalid type: boolean `true`, expected f64 at line 1 column 3",
            "hold_s: expected a number, not true",
        ),
        (
            "count: invalid value: integer `-1`, expected u32 at line 1 column 3",
            "count: expected a whole number ≥ 0, not -1",
        ),
    ];
    for (text, said) in cases {
        let (field, expected) = field_of(&format!("{prefix}{text}"));
        let e = super::ApiError::BadValue { field, expected };
        assert_eq!(e.to_string(), said, "{text}");
        for rust in ["f64", "u32", "`", "at line"] {
            assert!(!e.to_string().contains(rust), "{rust} in {e}");
        }
    }
}
