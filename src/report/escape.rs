//! Escaping of names that come from the user's files (file names, model names, warning
//! texts) in report.md and flights.csv. (report.html escapes with `svg::esc`.)

use std::borrow::Cow;

/// Text for a Markdown line or table cell: every character that Markdown (CommonMark,
/// GitHub tables) would read as markup is backslash-escaped, `&` included (entities), and
/// line breaks become spaces (a name cannot start a heading or a list).
pub(crate) fn md_text(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' | '`' | '*' | '_' | '[' | ']' | '<' | '>' | '|' | '~' | '&' | '#' | '!' | '('
            | ')' | '{' | '}' => {
                o.push('\\');
                o.push(c);
            }
            '\n' | '\r' => o.push(' '),
            c => o.push(c),
        }
    }
    o
}

/// `s` as a Markdown code span: fenced by one more backtick than its longest run of
/// backticks (so it cannot close early), line breaks as spaces.
pub(crate) fn md_code(s: &str) -> String {
    let s = s.replace(['\n', '\r'], " ");
    let longest = s.split(|c| c != '`').map(str::len).max().unwrap_or(0);
    let fence = "`".repeat(longest + 1);
    let pad = if s.starts_with('`') || s.ends_with('`') {
        " "
    } else {
        ""
    };
    format!("{fence}{pad}{s}{pad}{fence}")
}

/// A text cell of flights.csv neutralised against spreadsheet formula execution (OWASP,
/// "CSV Injection"): a cell starting with `=`, `+`, `-`, `@`, tab or carriage return gets
/// a leading `'`. Only for text cells (names, sources, warnings): numbers are written
/// without it, so a negative number stays a number.
pub(crate) fn csv_text(s: &str) -> Cow<'_, str> {
    if s.starts_with(['=', '+', '-', '@', '\t', '\r']) {
        Cow::Owned(format!("'{s}"))
    } else {
        Cow::Borrowed(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_escapes_hostile_file_and_model_names() {
        let hostile = "x](javascript:alert(1))<img src=x onerror=alert(1)>|*a*\n# h";
        let e = md_text(hostile);
        // Every markup character is preceded by a backslash; no line break survives.
        let b = e.as_bytes();
        for (i, c) in b.iter().enumerate() {
            if b"[]()<>|*#".contains(c) {
                assert_eq!(b[i - 1], b'\\', "unescaped {} in {e}", *c as char);
            }
        }
        assert!(!e.contains('\n'), "{e}");
        assert!(
            e.contains("\\]\\(") && e.contains("\\<img") && e.contains("\\|"),
            "{e}"
        );
        assert_eq!(md_code("a`b"), "``a`b``");
        assert_eq!(md_code("`x"), "`` `x ``");
        assert_eq!(md_text("flight_01.csv"), "flight\\_01.csv");
    }

    #[test]
    fn csv_cells_starting_with_formula_characters_are_neutralised() {
        for s in ["=1+1", "+1", "-1", "@SUM(A1)", "\tx", "\rx"] {
            assert_eq!(csv_text(s), format!("'{s}"));
        }
        assert_eq!(csv_text("flight#1"), "flight#1");
    }
}
