//! Command-line value syntax shared by the worker's and the client's parsers, so that
//! `--z-range` and vector flags read (and fail) the same way in every command.

/// `BOTTOM:TOP` (e.g. `40:260`, `-563:-415`) as `[bottom, top]`; only the syntax is checked
/// here, the order and range by each command's validator.
pub fn parse_range(s: &str) -> Result<[f64; 2], String> {
    let (a, b) =
        s.split_once(':').ok_or_else(|| format!("{s:?}: expected BOTTOM:TOP, e.g. 40:260"))?;
    let f =
        |v: &str| v.trim().parse::<f64>().map_err(|_| format!("{v:?} in {s:?} is not a number"));
    Ok([f(a)?, f(b)?])
}

/// `X,Y,Z` (e.g. `0,-1.5,2`) as `[x, y, z]`.
pub fn parse_vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|_| format!("{x:?} in {s:?} is not a number")))
        .collect::<Result<_, _>>()?;
    v.try_into().map_err(|_| format!("{s:?}: expected X,Y,Z"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_vectors_parse_with_signs_and_refuse_garbage() {
        assert_eq!(parse_range("-5:7.5").unwrap(), [-5.0, 7.5]);
        assert_eq!(parse_range(" 1 : 2 ").unwrap(), [1.0, 2.0]);
        assert!(parse_range("5").unwrap_err().contains("BOTTOM:TOP"));
        assert!(parse_range("a:2").unwrap_err().contains("\"a\""));
        assert_eq!(parse_vec3("0,-1.5,2").unwrap(), [0.0, -1.5, 2.0]);
        assert!(parse_vec3("1,2").unwrap_err().contains("X,Y,Z"));
        assert!(parse_vec3("1,x,2").unwrap_err().contains("\"x\""));
    }
}
