//! The usual `/diagnose` body read in one pass, without serde: the [`DiagnoseRequest`] that
//! `serde_json` would make of it, bit for bit, or nothing.
//!
//! `serde_json`'s correctly rounding number parser (`float_roundtrip`) costs about 500
//! instructions a number, and a measurement is tens of numbers: a quarter of the server's
//! instructions per request (issue 12). Here, with the digits scanned and accumulated eight at
//! a time:
//! - a number of at most 19 digits whose significand and power of ten are both exact in an
//!   `f64` is one IEEE division or product (Clinger's fast path, correctly rounded);
//! - a larger significand of at most 19 digits over `10^k`, `k ≤ 22` (17-digit measurements),
//!   is the `f64` whose rounding interval holds it, found by exact 128-bit integer comparisons
//!   with the midpoints around a first guess;
//! - any other number goes to the standard library's parser, also correctly rounded.
//!
//! So the values are those of `serde_json`.
//!
//! Anything unusual gives `None`, and the handler then parses the body with `serde_json`, whose
//! answer (a request, or the problem that names the bad member) stands unchanged: escapes in
//! strings, a member other than the four, a member twice, a number outside JSON's grammar or
//! the `f64` range, and any malformed text.

use uuid::Uuid;

use super::DiagnoseRequest;

/// `10^k` for `k` in `0..=22` as integers, for the exact comparisons of [`nearest_quotient`].
const POW10_EXACT: [u128; 23] = {
    let mut p = [1u128; 23];
    let mut k = 1;
    while k < 23 {
        p[k] = p[k - 1] * 10;
        k += 1;
    }
    p
};

/// The same powers as `f64`s, each exact (5²² < 2⁵³).
const POW10: [f64; 23] = {
    let mut p = [1.0; 23];
    let mut k = 1;
    while k < 23 {
        p[k] = POW10_EXACT[k] as f64;
        k += 1;
    }
    p
};

/// Most decimal digits a `u64` holds whatever they are (10¹⁹ − 1 < 2⁶⁴).
const EXACT_DIGITS: usize = 19;

/// Largest significand exact in an `f64`.
const EXACT_SIGNIFICAND: u64 = 1 << 53;

/// Reads `bytes` as a `/diagnose` request when it has the usual shape (see the module docs).
pub(super) fn read(bytes: &[u8]) -> Option<DiagnoseRequest> {
    let mut c = Cursor::new(std::str::from_utf8(bytes).ok()?);
    c.skip_ws();
    c.expect(b'{')?;
    c.skip_ws();
    // `Some(value)` once a member is read, so that a repeated one is declined
    let (mut case, mut classifier_id, mut samples, mut threshold) = (None, None, None, None);
    if c.peek() == Some(b'}') {
        c.at += 1;
    } else {
        loop {
            let key = c.string()?;
            c.skip_ws();
            c.expect(b':')?;
            c.skip_ws();
            match key {
                "case" if case.is_none() => {
                    case = Some(if c.null() {
                        None
                    } else {
                        Some(c.string()?.to_owned())
                    });
                }
                "classifier_id" if classifier_id.is_none() => {
                    classifier_id = Some(if c.null() {
                        None
                    } else {
                        Some(c.string()?.parse::<Uuid>().ok()?)
                    });
                }
                "samples" if samples.is_none() => samples = Some(c.rows()?),
                "threshold" if threshold.is_none() => {
                    threshold = Some(if c.null() { None } else { Some(c.number()?) });
                }
                _ => return None,
            }
            c.skip_ws();
            match c.next()? {
                b',' => c.skip_ws(),
                b'}' => break,
                _ => return None,
            }
        }
    }
    c.skip_ws();
    if c.at != c.bytes.len() {
        return None;
    }
    Some(DiagnoseRequest {
        case: case.flatten(),
        classifier_id: classifier_id.flatten(),
        samples: samples?,
        threshold: threshold.flatten(),
    })
}

/// A position in the body.
struct Cursor<'a> {
    text: &'a str,
    bytes: &'a [u8],
    at: usize,
}

/// The first 19 significant digits of a number as an integer (exact: below 10¹⁹ < 2⁶⁴), and
/// how many there are in all.
#[derive(Default)]
struct Significand {
    value: u64,
    digits: usize,
}

impl Significand {
    fn push(&mut self, run: &[u8]) {
        let mut head = &run[..run.len().min(EXACT_DIGITS.saturating_sub(self.digits))];
        while let Some((eight, rest)) = head.split_first_chunk::<8>() {
            self.value = self.value * 100_000_000 + eight_digits_value(u64::from_le_bytes(*eight));
            head = rest;
        }
        for &d in head {
            self.value = self.value * 10 + u64::from(d - b'0');
        }
        self.digits += run.len();
    }
}

/// Whether eight bytes (read little-endian) are all ASCII digits. Exact: below the first byte
/// that is not a digit, no carry or borrow reaches it, and its own test fails (below `'0'` the
/// subtraction sets its top bit, above `'9'` the addition or the subtraction does).
fn all_eight_digits(v: u64) -> bool {
    let above_nine = v.wrapping_add(0x4646_4646_4646_4646);
    let below_zero = v.wrapping_sub(0x3030_3030_3030_3030);
    (above_nine | below_zero) & 0x8080_8080_8080_8080 == 0
}

/// The value of eight ASCII digits read little-endian (the first digit in the lowest byte):
/// pairs, then fours, then all eight, by three multiplications.
fn eight_digits_value(v: u64) -> u64 {
    const LOW_OF_FOURS: u64 = 0x0000_00ff_0000_00ff;
    let v = v.wrapping_sub(0x3030_3030_3030_3030);
    let pairs = v.wrapping_mul(10).wrapping_add(v >> 8);
    let hundreds = (pairs & LOW_OF_FOURS).wrapping_mul(100 + (1_000_000 << 32));
    let ones = ((pairs >> 16) & LOW_OF_FOURS).wrapping_mul(1 + (10_000 << 32));
    hundreds.wrapping_add(ones) >> 32
}

impl<'a> Cursor<'a> {
    fn new(text: &'a str) -> Self {
        Self {
            text,
            bytes: text.as_bytes(),
            at: 0,
        }
    }

    /// The decimal digits from here on, consumed.
    fn digit_run(&mut self) -> &'a [u8] {
        let rest = &self.bytes[self.at.min(self.bytes.len())..];
        let mut n = 0;
        // eight at a time while they are all digits, then one by one
        while let Some(eight) = rest.get(n..).and_then(|r| r.first_chunk::<8>())
            && all_eight_digits(u64::from_le_bytes(*eight))
        {
            n += 8;
        }
        while rest.get(n).is_some_and(u8::is_ascii_digit) {
            n += 1;
        }
        self.at += n;
        &rest[..n]
    }

    fn peek(&self) -> Option<u8> {
        self.bytes.get(self.at).copied()
    }

    fn next(&mut self) -> Option<u8> {
        let b = self.peek()?;
        self.at += 1;
        Some(b)
    }

    fn expect(&mut self, byte: u8) -> Option<()> {
        (self.next()? == byte).then_some(())
    }

    /// JSON's whitespace: space, tab, line feed, carriage return.
    fn skip_ws(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.peek() {
            self.at += 1;
        }
    }

    /// `null`, consumed when it is next.
    fn null(&mut self) -> bool {
        let found = self.bytes[self.at.min(self.bytes.len())..].starts_with(b"null");
        if found {
            self.at += 4;
        }
        found
    }

    /// A string without escapes or control characters.
    fn string(&mut self) -> Option<&'a str> {
        self.expect(b'"')?;
        let start = self.at;
        loop {
            match self.next()? {
                b'"' => break,
                b'\\' | 0..0x20 => return None,
                _ => {}
            }
        }
        self.text.get(start..self.at - 1)
    }

    /// An array of arrays of numbers.
    fn rows(&mut self) -> Option<Vec<Vec<f64>>> {
        self.expect(b'[')?;
        self.skip_ws();
        let mut rows: Vec<Vec<f64>> = Vec::new();
        if self.peek() == Some(b']') {
            self.at += 1;
            return Some(rows);
        }
        loop {
            self.expect(b'[')?;
            self.skip_ws();
            let mut row = Vec::with_capacity(rows.last().map_or(0, Vec::len));
            if self.peek() == Some(b']') {
                self.at += 1;
            } else {
                loop {
                    row.push(self.number()?);
                    self.skip_ws();
                    match self.next()? {
                        b',' => self.skip_ws(),
                        b']' => break,
                        _ => return None,
                    }
                }
            }
            rows.push(row);
            self.skip_ws();
            match self.next()? {
                b',' => self.skip_ws(),
                b']' => return Some(rows),
                _ => return None,
            }
        }
    }

    /// A number in JSON's grammar, `-?(0|[1-9][0-9]*)(\.[0-9]+)?([eE][+-]?[0-9]+)?`, as the
    /// nearest `f64`; `None` outside the grammar, beyond the `f64` range, or with an exponent of
    /// more than four digits.
    fn number(&mut self) -> Option<f64> {
        let start = self.at;
        let negative = self.peek() == Some(b'-');
        if negative {
            self.at += 1;
        }
        let mut significand = Significand::default();
        match self.digit_run() {
            [] | [b'0', _, ..] => return None,
            b"0" => {}
            int => significand.push(int),
        }
        // the power of ten of the significand's last digit
        let mut exponent = 0i32;
        let mut integer = true;
        if self.peek() == Some(b'.') {
            self.at += 1;
            integer = false;
            let fraction = self.digit_run();
            if fraction.is_empty() {
                return None;
            }
            exponent = -i32::try_from(fraction.len()).ok()?;
            // a fraction's leading zeros are not significant digits
            let zeros = match significand.digits {
                0 => fraction.iter().take_while(|&&d| d == b'0').count(),
                _ => 0,
            };
            significand.push(&fraction[zeros..]);
        }
        if let Some(b'e' | b'E') = self.peek() {
            self.at += 1;
            integer = false;
            let exponent_negative = match self.peek()? {
                b'-' => {
                    self.at += 1;
                    true
                }
                b'+' => {
                    self.at += 1;
                    false
                }
                _ => false,
            };
            let e = match self.digit_run() {
                [] => return None,
                run if run.len() > 4 => return None,
                run => run.iter().fold(0i32, |e, &d| e * 10 + i32::from(d - b'0')),
            };
            exponent += if exponent_negative { -e } else { e };
        }
        let Significand { value, digits } = significand;
        let magnitude = if digits <= EXACT_DIGITS && integer {
            // serde_json's integers: a u64, converted with one rounding
            value as f64
        } else if digits <= EXACT_DIGITS
            && value <= EXACT_SIGNIFICAND
            && exponent.unsigned_abs() <= 22
        {
            let (s, p) = (value as f64, POW10[exponent.unsigned_abs() as usize]);
            if exponent < 0 { s / p } else { s * p }
        } else if let Some(v) = (digits <= EXACT_DIGITS && (-22..0).contains(&exponent))
            .then(|| nearest_quotient(value, exponent.unsigned_abs()))
            .flatten()
        {
            v
        } else {
            let text = self.text.get(start..self.at)?;
            return text.parse::<f64>().ok().filter(|v| v.is_finite());
        };
        Some(if negative { -magnitude } else { magnitude })
    }
}

/// The `f64` nearest to `s / 10^k` (ties to even), for `k` in `1..=22`, by exact integer
/// comparisons with the midpoints around a first guess; `None` where those would not fit 128
/// bits (quotients above 2⁵³ or below 2⁻¹¹) or the guess sits on a power of two, whose lower
/// neighbour is nearer.
fn nearest_quotient(s: u64, k: u32) -> Option<f64> {
    let p10 = POW10_EXACT.get(k as usize).copied()?;
    // within two units in the last place: s rounds once to an f64, the quotient once more
    let mut c = s as f64 / POW10[k as usize];
    for _ in 0..4 {
        if !c.is_normal() || c < 0.0 {
            return None;
        }
        let bits = c.to_bits();
        let biased = (bits >> 52) & 0x7ff;
        let m = u128::from((bits & ((1 << 52) - 1)) | (1 << 52));
        if m == 1 << 52 {
            return None;
        }
        // c = m·2^e, its neighbours' midpoints (2m ± 1)·2^(e−1); compared with s/10^k after
        // scaling all by 2^(1−e)·10^k
        let shift = 1 - (biased as i64 - 1075);
        if !(0..=64).contains(&shift) {
            return None;
        }
        let scaled = u128::from(s) << shift;
        let (above, below) = ((2 * m + 1) * p10, (2 * m - 1) * p10);
        c = if scaled > above {
            f64::from_bits(bits + 1)
        } else if scaled < below {
            f64::from_bits(bits - 1)
        } else if scaled == above {
            return Some(if m % 2 == 0 {
                c
            } else {
                f64::from_bits(bits + 1)
            });
        } else if scaled == below {
            return Some(if m % 2 == 0 {
                c
            } else {
                f64::from_bits(bits - 1)
            });
        } else {
            return Some(c);
        };
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    type Bits = (Option<String>, Option<Uuid>, Vec<Vec<u64>>, Option<u64>);

    /// The request as bits, so that `-0.0` and `0.0` differ.
    fn bits(r: &DiagnoseRequest) -> Bits {
        (
            r.case.clone(),
            r.classifier_id,
            r.samples
                .iter()
                .map(|row| row.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
                .collect::<Vec<_>>(),
            r.threshold.map(f64::to_bits),
        )
    }

    /// What `serde_json` makes of `text`, against what [`read`] does: equal when `read`
    /// answers. Returns whether it answered.
    fn agrees(text: &str) -> Result<bool, TestCaseError> {
        let ours = read(text.as_bytes());
        let theirs = serde_json::from_slice::<DiagnoseRequest>(text.as_bytes());
        match (&ours, &theirs) {
            (Some(o), Ok(t)) => prop_assert_eq!(bits(o), bits(t), "{}", text),
            (Some(_), Err(e)) => prop_assert!(false, "read {text:?}, serde_json: {e}"),
            (None, _) => {}
        }
        Ok(ours.is_some())
    }

    fn number_via_serde(text: &str) -> Option<f64> {
        serde_json::from_str::<f64>(text).ok()
    }

    fn number_here(text: &str) -> Option<f64> {
        let mut c = Cursor::new(text);
        c.number().filter(|_| c.at == text.len())
    }

    #[test]
    fn the_usual_body_is_read() {
        let text = r#"{"case": "three-tank", "threshold": 0.5, "samples": [[0.5096382816045882, 0.24820577553692874, 0.36676628715877746], [0.507281653173017, -2.5e-3, 1E+2], [0, -0, 7]]}"#;
        assert!(matches!(agrees(text), Ok(true)), "{text}");
        let r = read(text.as_bytes()).expect("read");
        assert_eq!(r.case.as_deref(), Some("three-tank"));
        assert_eq!(r.samples[1], [0.507281653173017, -0.0025, 100.0]);
        assert_eq!(r.samples[2][1].to_bits(), (-0.0f64).to_bits());
        let id = r#"{"classifier_id": "67e55044-10b1-426f-9247-bb680e5fe0c8", "case": null, "threshold": null, "samples": []}"#;
        assert!(matches!(agrees(id), Ok(true)), "{id}");
    }

    #[test]
    fn unusual_bodies_are_left_to_serde() {
        for text in [
            r#"{"case": "three\u002dtank", "samples": []}"#,
            r#"{"case": "a", "case": "b", "samples": []}"#,
            r#"{"samples": [], "extra": 1}"#,
            r#"{"case": "three-tank"}"#,
            r#"{"samples": [[01]]}"#,
            r#"{"samples": [[1.]]}"#,
            r#"{"samples": [[.5]]}"#,
            r#"{"samples": [[1e400]]}"#,
            r#"{"samples": [[1,]]}"#,
            r#"{"samples": [[1]]} x"#,
            r#"{"samples": [[NaN]]}"#,
            r#"{"samples": [[1]], "threshold": "0.5"}"#,
            r#"{"classifier_id": "not-a-uuid", "samples": []}"#,
            "{\"samples\": [[1]]\u{b}}",
        ] {
            assert_eq!(read(text.as_bytes()).map(|r| bits(&r)), None, "{text}");
        }
    }

    #[test]
    fn numbers_equal_serde_json_on_hand_cases() {
        for text in [
            "0",
            "-0",
            "0.0",
            "-0.0",
            "1",
            "9007199254740993",
            "18446744073709551615",
            "18446744073709551616",
            "123456789012345678901234567890",
            "0.1",
            "0.30000000000000004",
            "2.2250738585072011e-308",
            "4.9e-324",
            "1e-400",
            "1.7976931348623157e308",
            "0.000000000000000000000000000001",
            "1e22",
            "1e23",
            "9007199254740992e22",
            "9007199254740993e-22",
            "0.24820577553692874",
            "-1.5E+05",
            "5e-0005",
        ] {
            let (ours, theirs) = (number_here(text), number_via_serde(text));
            assert_eq!(ours.map(f64::to_bits), theirs.map(f64::to_bits), "{text}");
        }
    }

    /// A JSON number's text: digits, a fraction, an exponent, in JSON's grammar.
    fn json_number() -> impl Strategy<Value = String> {
        (
            any::<bool>(),
            prop_oneof![Just("0".to_string()), "[1-9][0-9]{0,24}"],
            prop::option::of("[0-9]{1,25}"),
            prop::option::of(("[eE]", "[+-]?", "[0-9]{1,3}")),
        )
            .prop_map(|(negative, int, frac, exp)| {
                let mut s = String::new();
                if negative {
                    s.push('-');
                }
                s.push_str(&int);
                if let Some(f) = frac {
                    s.push('.');
                    s.push_str(&f);
                }
                if let Some((e, sign, digits)) = exp {
                    s.push_str(&e);
                    s.push_str(&sign);
                    s.push_str(&digits);
                }
                s
            })
    }

    /// An `f64` as a plant writes it: shortest round trip, fixed or with an exponent.
    fn written_f64() -> impl Strategy<Value = String> {
        (any::<f64>(), 0..3u8).prop_filter_map("finite", |(v, style)| {
            v.is_finite().then(|| match style {
                0 => format!("{v}"),
                1 => format!("{v:e}"),
                _ => format!("{v:?}"),
            })
        })
    }

    /// A value as a plant's sensors give it, `1e-4` to `1e4`, shortest round trip: mostly 16
    /// and 17 significant digits.
    fn measured_f64() -> impl Strategy<Value = String> {
        (-4.0..4.0f64, any::<bool>()).prop_map(|(log, exp)| {
            let v = 10f64.powf(log);
            if exp {
                format!("{v:e}")
            } else {
                format!("{v}")
            }
        })
    }

    /// A body: the four members or some of them, in any order, maybe one repeated or unknown,
    /// with random whitespace.
    fn body() -> impl Strategy<Value = String> {
        let ws = prop::sample::select(vec!["", " ", "\n", "\t ", "\r\n"]);
        let number = prop_oneof![written_f64(), json_number(), measured_f64()];
        let rows = prop::collection::vec(prop::collection::vec(number.clone(), 0..4), 0..4);
        let case = prop_oneof![
            Just("null".to_string()),
            "\"[a-z-]{0,12}\"",
            Just("\"t\\u00e9\"".to_string()),
            Just("\"été\"".to_string()),
        ];
        let id = prop_oneof![
            Just("null".to_string()),
            any::<u128>().prop_map(|v| format!("\"{}\"", Uuid::from_u128(v))),
            any::<u128>().prop_map(|v| format!("\"{}\"", Uuid::from_u128(v).simple())),
            Just("\"x\"".to_string()),
        ];
        let threshold = prop_oneof![Just("null".to_string()), number];
        (
            rows,
            case,
            id,
            threshold,
            // each member at most once, samples mostly there, sometimes one repeated or unknown
            (
                prop::sample::subsequence(vec![0usize, 1, 3], 0..=3),
                prop::option::weighted(0.9, Just(2usize)),
                prop::option::weighted(0.1, 4..6usize),
            )
                .prop_flat_map(|(mut order, samples, extra)| {
                    order.extend(samples);
                    order.extend(extra);
                    Just(order).prop_shuffle()
                }),
            prop::collection::vec(ws, 12),
        )
            .prop_map(|(rows, case, id, threshold, order, ws)| {
                let samples = format!(
                    "[{}]",
                    rows.iter()
                        .map(|r| format!("[{}]", r.join(&format!(",{}", ws[0]))))
                        .collect::<Vec<_>>()
                        .join(&format!("{},{}", ws[1], ws[2]))
                );
                let members: Vec<String> = order
                    .iter()
                    .map(|&m| match m {
                        0 => format!("\"case\"{}:{}{case}", ws[3], ws[4]),
                        1 => format!("\"classifier_id\":{}{id}", ws[5]),
                        2 | 5 => format!("\"samples\":{}{samples}", ws[6]),
                        3 => format!("\"threshold\"{}:{threshold}", ws[7]),
                        _ => "\"other\": 1".to_string(),
                    })
                    .collect();
                format!(
                    "{}{{{}{}{}}}{}",
                    ws[8],
                    ws[9],
                    members.join(&format!("{},{}", ws[10], ws[11])),
                    ws[9],
                    ws[10]
                )
            })
    }

    #[test]
    fn many_generated_bodies_are_read_not_only_declined() {
        use proptest::strategy::ValueTree;
        use proptest::test_runner::TestRunner;
        let mut runner = TestRunner::deterministic();
        let (mut read_here, mut read_by_serde, total) = (0, 0, 2000);
        for _ in 0..total {
            let text = body().new_tree(&mut runner).expect("a body").current();
            read_here += usize::from(matches!(agrees(&text), Ok(true)));
            read_by_serde += usize::from(serde_json::from_str::<DiagnoseRequest>(&text).is_ok());
        }
        // `cargo test --lib many_generated -- --nocapture` shows the counts
        eprintln!("{read_here} read here, {read_by_serde} by serde_json, of {total} bodies");
        // every body serde_json reads is read here but for escapes and long exponents
        assert!(
            read_here * 10 >= read_by_serde * 8 && read_here * 2 >= total,
            "{read_here} read here, {read_by_serde} by serde_json, of {total}"
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn eight_bytes_at_once_equal_one_by_one(bytes in prop::array::uniform8(prop_oneof![
            4 => b'0'..=b'9',
            1 => any::<u8>(),
        ])) {
            let v = u64::from_le_bytes(bytes);
            prop_assert_eq!(all_eight_digits(v), bytes.iter().all(u8::is_ascii_digit), "{:?}", bytes);
            if bytes.iter().all(u8::is_ascii_digit) {
                let one_by_one = bytes.iter().fold(0u64, |a, &d| a * 10 + u64::from(d - b'0'));
                prop_assert_eq!(eight_digits_value(v), one_by_one);
            }
        }

        #[test]
        fn numbers_equal_serde_json(text in prop_oneof![json_number(), written_f64(), measured_f64()]) {
            let (ours, theirs) = (number_here(&text), number_via_serde(&text));
            match ours {
                // the same bits wherever read answers, and read answers for every number
                // serde_json reads, but for exponents of five digits and more
                Some(v) => prop_assert_eq!(Some(v.to_bits()), theirs.map(f64::to_bits), "{}", text),
                None => prop_assert!(theirs.is_none(), "{} declined, serde_json: {:?}", text, theirs),
            }
        }

        #[test]
        fn quotients_are_the_nearest_f64(s in (1u64 << 53)..10_000_000_000_000_000_000, k in 1..=22u32) {
            let want: f64 = format!("{s}e-{k}").parse().expect("a number");
            match nearest_quotient(s, k) {
                Some(v) => prop_assert_eq!(v.to_bits(), want.to_bits(), "{}e-{}", s, k),
                // only outside the range the integers hold, or on a power of two
                None => prop_assert!(
                    !(2f64.powi(-11)..2f64.powi(53)).contains(&want) || want == 2f64.powi(want.log2().round() as i32),
                    "{}e-{} declined", s, k
                ),
            }
        }

        #[test]
        fn bodies_read_equal_serde_json(text in body()) {
            agrees(&text)?;
        }

        #[test]
        fn a_plain_body_is_always_read(
            rows in prop::collection::vec(
                prop::collection::vec(prop_oneof![written_f64(), measured_f64()], 1..4),
                1..11,
            ),
            threshold in 0.0..=1.0f64,
        ) {
            let rows: Vec<String> = rows.iter().map(|r| format!("[{}]", r.join(", "))).collect();
            let text = format!(
                "{{\"case\": \"three-tank\", \"threshold\": {threshold}, \"samples\": [{}]}}",
                rows.join(", ")
            );
            prop_assert!(agrees(&text)?, "declined {}", text);
        }

        #[test]
        fn mutated_bodies_read_equal_serde_json(
            text in body(),
            at in any::<prop::sample::Index>(),
            byte in prop::sample::select(b"{}[],:\"\\ 0123456789.eE+-nulx\x0b".to_vec()),
            edit in 0..3u8,
        ) {
            let mut bytes = text.into_bytes();
            let i = at.index(bytes.len() + 1);
            match edit {
                0 => bytes.insert(i, byte),
                1 if i < bytes.len() => { bytes.remove(i); }
                _ if i < bytes.len() => bytes[i] = byte,
                _ => bytes.push(byte),
            }
            let text = String::from_utf8_lossy(&bytes).into_owned();
            agrees(&text)?;
        }
    }
}
