//! How the binaries print an error: one line, each cause after a `: `, and a cause whose text
//! the line already holds (an error that shows its source in its own message) not repeated.

/// The one-line report of `e` and its chain of sources.
pub fn one_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = String::new();
    let mut next: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = next {
        let text = err.to_string().replace(['\n', '\r'], " ");
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
        next = err.source();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("/x.toml: cannot read: {source}")]
    struct Read {
        source: std::io::Error,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("invalid configuration")]
    struct Outer(#[source] Read);

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let inner = Read { source: std::io::Error::from(std::io::ErrorKind::NotFound) };
        let line = one_line(&Outer(inner));
        assert_eq!(line, "invalid configuration: /x.toml: cannot read: entity not found");
    }
}
