//! The expression language of user-defined plants: a lexer and a Pratt parser to a small tree.
//!
//! - numbers such as `2`, `0.5`, `.5`, `1e-5`, `6.32E+3`; the constant `pi`;
//! - `+ - * / ^` with the usual precedence, `^` right-associative and binding tighter than a
//!   unary minus (`-2^2 = -4`, `2^-1 = 0.5`, `2^3^2 = 512`); parentheses;
//! - comparisons `< <= > >= == !=` (lowest precedence, non-associative), meant for the first
//!   argument of `if(condition, then, else)`;
//! - the functions `sqrt exp log sin cos tan tanh abs sign` (one argument), `pow` (two), `min`
//!   and `max` (two or more) and `if` (three);
//! - names: letters, digits and `_`, not starting with a digit.
//!
//! A hand-written Pratt parser is less code than a parser-combinator crate for this grammar
//! and gives exact character positions in its errors. Nesting is bounded
//! ([`MAX_NESTING`]), so no input can exhaust the stack. Positions are 1-based characters.

/// Deepest nesting of parentheses, calls and unary operators accepted.
pub const MAX_NESTING: usize = 64;

/// A binary arithmetic operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinaryOp {
    /// `+`
    Add,
    /// `-`
    Sub,
    /// `*`
    Mul,
    /// `/`
    Div,
    /// `^`
    Pow,
}

/// A comparison (its value is 1 when true, 0 when false; its derivative is zero).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Comparison {
    /// `<`
    Less,
    /// `<=`
    LessEqual,
    /// `>`
    Greater,
    /// `>=`
    GreaterEqual,
    /// `==`
    Equal,
    /// `!=`
    NotEqual,
}

impl Comparison {
    /// Whether `a op b` holds.
    pub fn holds(self, a: f64, b: f64) -> bool {
        match self {
            Self::Less => a < b,
            Self::LessEqual => a <= b,
            Self::Greater => a > b,
            Self::GreaterEqual => a >= b,
            Self::Equal => a == b,
            Self::NotEqual => a != b,
        }
    }
}

/// A built-in function.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Function {
    /// `sqrt(x)`
    Sqrt,
    /// `exp(x)`
    Exp,
    /// `log(x)`, the natural logarithm.
    Log,
    /// `sin(x)`
    Sin,
    /// `cos(x)`
    Cos,
    /// `tan(x)`
    Tan,
    /// `tanh(x)`
    Tanh,
    /// `abs(x)`
    Abs,
    /// `sign(x)`: −1, 0 or 1 (derivative zero).
    Sign,
    /// `pow(x, y)` = `x ^ y`.
    Pow,
    /// `min(a, b, …)`; the derivative follows the selected argument.
    Min,
    /// `max(a, b, …)`; the derivative follows the selected argument.
    Max,
    /// `if(condition, then, else)`: `then` where the condition is non-zero.
    If,
}

impl Function {
    /// Every function with its name.
    pub const ALL: [(&'static str, Function); 13] = [
        ("sqrt", Self::Sqrt),
        ("exp", Self::Exp),
        ("log", Self::Log),
        ("sin", Self::Sin),
        ("cos", Self::Cos),
        ("tan", Self::Tan),
        ("tanh", Self::Tanh),
        ("abs", Self::Abs),
        ("sign", Self::Sign),
        ("pow", Self::Pow),
        ("min", Self::Min),
        ("max", Self::Max),
        ("if", Self::If),
    ];

    /// The function of this name.
    pub fn named(name: &str) -> Option<Self> {
        Self::ALL.iter().find(|(n, _)| *n == name).map(|&(_, f)| f)
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(_, f)| *f == self)
            .map_or("?", |(n, _)| n)
    }

    /// The numbers of arguments it takes: `(min, max)`.
    pub fn arity(self) -> (usize, usize) {
        match self {
            Self::Pow => (2, 2),
            Self::Min | Self::Max => (2, usize::MAX),
            Self::If => (3, 3),
            _ => (1, 1),
        }
    }
}

/// Whether `name` is reserved (a function or `pi`) and cannot name a quantity.
pub fn is_reserved(name: &str) -> bool {
    name == "pi" || Function::named(name).is_some()
}

/// Whether `name` is a valid name: letters, digits and `_`, not starting with a digit.
pub fn is_valid_name(name: &str) -> bool {
    let mut chars = name.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A parsed expression.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    /// A number (`pi` included).
    Number(f64),
    /// A name, with its 1-based position.
    Name {
        /// The name.
        name: String,
        /// Where it starts.
        position: usize,
    },
    /// `-x`
    Negate(Box<Expr>),
    /// `a op b`
    Binary(BinaryOp, Box<Expr>, Box<Expr>),
    /// `a cmp b`
    Compare(Comparison, Box<Expr>, Box<Expr>),
    /// `f(args…)`
    Call(Function, Vec<Expr>),
}

/// Why an expression does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message} at {position}")]
pub struct ParseError {
    /// What is wrong.
    pub message: String,
    /// 1-based character position.
    pub position: usize,
}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Number(f64),
    Name(String),
    Op(char),
    Compare(Comparison),
    LeftParen,
    RightParen,
    Comma,
    End,
}

fn describe(t: &Token) -> String {
    match t {
        Token::Number(v) => format!("number {v}"),
        Token::Name(n) => format!("name '{n}'"),
        Token::Op(c) => format!("'{c}'"),
        Token::Compare(_) => "a comparison".into(),
        Token::LeftParen => "'('".into(),
        Token::RightParen => "')'".into(),
        Token::Comma => "','".into(),
        Token::End => "the end of the expression".into(),
    }
}

fn lex(text: &str) -> Result<Vec<(Token, usize)>, ParseError> {
    let chars: Vec<char> = text.chars().collect();
    let mut tokens = Vec::new();
    let mut i = 0;
    let error = |message: String, at: usize| ParseError {
        message,
        position: at + 1,
    };
    while i < chars.len() {
        let c = chars[i];
        let start = i;
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        if c.is_ascii_digit() || (c == '.' && chars.get(i + 1).is_some_and(char::is_ascii_digit)) {
            while i < chars.len() && chars[i].is_ascii_digit() {
                i += 1;
            }
            if i < chars.len() && chars[i] == '.' {
                i += 1;
                while i < chars.len() && chars[i].is_ascii_digit() {
                    i += 1;
                }
            }
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                let mut j = i + 1;
                if j < chars.len() && (chars[j] == '+' || chars[j] == '-') {
                    j += 1;
                }
                if !(j < chars.len() && chars[j].is_ascii_digit()) {
                    return Err(error("malformed exponent in a number".into(), start));
                }
                while j < chars.len() && chars[j].is_ascii_digit() {
                    j += 1;
                }
                i = j;
            }
            let literal: String = chars[start..i].iter().collect();
            let value: f64 = literal
                .parse()
                .map_err(|_| error(format!("malformed number '{literal}'"), start))?;
            if !value.is_finite() {
                return Err(error(format!("number '{literal}' overflows"), start));
            }
            if chars
                .get(i)
                .is_some_and(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '.')
            {
                return Err(error(format!("malformed number '{literal}…'"), start));
            }
            tokens.push((Token::Number(value), start));
            continue;
        }
        if c.is_ascii_alphabetic() || c == '_' {
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            tokens.push((Token::Name(chars[start..i].iter().collect()), start));
            continue;
        }
        let next = chars.get(i + 1).copied();
        let (token, width) = match (c, next) {
            ('<', Some('=')) => (Token::Compare(Comparison::LessEqual), 2),
            ('>', Some('=')) => (Token::Compare(Comparison::GreaterEqual), 2),
            ('=', Some('=')) => (Token::Compare(Comparison::Equal), 2),
            ('!', Some('=')) => (Token::Compare(Comparison::NotEqual), 2),
            ('<', _) => (Token::Compare(Comparison::Less), 1),
            ('>', _) => (Token::Compare(Comparison::Greater), 1),
            ('+' | '-' | '*' | '/' | '^', _) => (Token::Op(c), 1),
            ('(', _) => (Token::LeftParen, 1),
            (')', _) => (Token::RightParen, 1),
            (',', _) => (Token::Comma, 1),
            _ => return Err(error(format!("unexpected character '{c}'"), start)),
        };
        tokens.push((token, start));
        i += width;
    }
    tokens.push((Token::End, chars.len()));
    Ok(tokens)
}

struct Parser {
    tokens: Vec<(Token, usize)>,
    next: usize,
    depth: usize,
}

impl Parser {
    fn peek(&self) -> &Token {
        &self.tokens[self.next.min(self.tokens.len() - 1)].0
    }

    fn position(&self) -> usize {
        self.tokens[self.next.min(self.tokens.len() - 1)].1 + 1
    }

    fn bump(&mut self) -> Token {
        let t = self.peek().clone();
        if self.next < self.tokens.len() - 1 {
            self.next += 1;
        }
        t
    }

    fn error<T>(&self, message: String) -> Result<T, ParseError> {
        Err(ParseError {
            message,
            position: self.position(),
        })
    }

    fn expect(&mut self, want: &Token, what: &str) -> Result<(), ParseError> {
        if self.peek() == want {
            self.bump();
            Ok(())
        } else {
            let found = describe(self.peek());
            self.error(format!("expected {what}, found {found}"))
        }
    }

    fn enter(&mut self) -> Result<(), ParseError> {
        self.depth += 1;
        if self.depth > MAX_NESTING {
            return self.error(format!("nesting deeper than {MAX_NESTING}"));
        }
        Ok(())
    }

    /// expression := sum (comparison sum)?
    fn expression(&mut self) -> Result<Expr, ParseError> {
        let left = self.binary(0)?;
        if let Token::Compare(op) = *self.peek() {
            self.bump();
            let right = self.binary(0)?;
            if matches!(self.peek(), Token::Compare(_)) {
                return self.error("comparisons do not chain; use if() twice".into());
            }
            return Ok(Expr::Compare(op, Box::new(left), Box::new(right)));
        }
        Ok(left)
    }

    /// Binding powers: `+ -` 1, `* /` 2, unary minus 3, `^` 4 (right-associative).
    fn binary(&mut self, min_power: u8) -> Result<Expr, ParseError> {
        let mut left = self.prefix()?;
        loop {
            let (op, power, right_power) = match self.peek() {
                Token::Op('+') => (BinaryOp::Add, 1, 2),
                Token::Op('-') => (BinaryOp::Sub, 1, 2),
                Token::Op('*') => (BinaryOp::Mul, 2, 3),
                Token::Op('/') => (BinaryOp::Div, 2, 3),
                // right-associative, and its right side may start with a unary minus
                Token::Op('^') => (BinaryOp::Pow, 4, 4),
                _ => break,
            };
            if power < min_power {
                break;
            }
            self.bump();
            self.enter()?;
            let right = self.binary(right_power)?;
            self.depth -= 1;
            left = Expr::Binary(op, Box::new(left), Box::new(right));
        }
        Ok(left)
    }

    fn prefix(&mut self) -> Result<Expr, ParseError> {
        let position = self.position();
        match self.bump() {
            Token::Number(v) => Ok(Expr::Number(v)),
            Token::Op('-') => {
                self.enter()?;
                // binds looser than ^: -2^2 = -(2^2)
                let operand = self.binary(3)?;
                self.depth -= 1;
                Ok(Expr::Negate(Box::new(operand)))
            }
            Token::Op('+') => {
                self.enter()?;
                let operand = self.binary(3)?;
                self.depth -= 1;
                Ok(operand)
            }
            Token::LeftParen => {
                self.enter()?;
                let inner = self.expression()?;
                self.expect(&Token::RightParen, "')'")?;
                self.depth -= 1;
                Ok(inner)
            }
            Token::Name(name) => {
                if *self.peek() == Token::LeftParen {
                    let Some(function) = Function::named(&name) else {
                        return Err(ParseError {
                            message: format!("unknown function '{name}'"),
                            position,
                        });
                    };
                    self.bump();
                    self.enter()?;
                    let mut args = Vec::new();
                    if *self.peek() != Token::RightParen {
                        loop {
                            args.push(self.expression()?);
                            if *self.peek() == Token::Comma {
                                self.bump();
                            } else {
                                break;
                            }
                        }
                    }
                    self.expect(&Token::RightParen, "',' or ')'")?;
                    self.depth -= 1;
                    let (lo, hi) = function.arity();
                    if args.len() < lo || args.len() > hi {
                        let wanted = match (lo, hi) {
                            (lo, hi) if lo == hi => format!("{lo}"),
                            (lo, usize::MAX) => format!("at least {lo}"),
                            (lo, hi) => format!("{lo} to {hi}"),
                        };
                        return Err(ParseError {
                            message: format!(
                                "{name}() takes {wanted} argument{}, got {}",
                                if wanted == "1" { "" } else { "s" },
                                args.len()
                            ),
                            position,
                        });
                    }
                    Ok(Expr::Call(function, args))
                } else if name == "pi" {
                    Ok(Expr::Number(std::f64::consts::PI))
                } else if Function::named(&name).is_some() {
                    Err(ParseError {
                        message: format!("function '{name}' needs its arguments in parentheses"),
                        position,
                    })
                } else {
                    Ok(Expr::Name { name, position })
                }
            }
            other => Err(ParseError {
                message: format!(
                    "expected a number, a name or '(', found {}",
                    describe(&other)
                ),
                position,
            }),
        }
    }
}

/// Parses one expression.
///
/// # Errors
/// [`ParseError`] with what is wrong and where.
pub fn parse(text: &str) -> Result<Expr, ParseError> {
    let tokens = lex(text)?;
    let mut parser = Parser {
        tokens,
        next: 0,
        depth: 0,
    };
    let expr = parser.expression()?;
    if *parser.peek() != Token::End {
        let found = describe(parser.peek());
        return parser.error(format!("unexpected {found}"));
    }
    Ok(expr)
}

impl Expr {
    /// Every name the expression uses, with its position, in order of appearance.
    pub fn names(&self) -> Vec<(&str, usize)> {
        let mut out = Vec::new();
        self.visit_names(&mut out);
        out
    }

    fn visit_names<'a>(&'a self, out: &mut Vec<(&'a str, usize)>) {
        match self {
            Self::Number(_) => {}
            Self::Name { name, position } => out.push((name, *position)),
            Self::Negate(a) => a.visit_names(out),
            Self::Binary(_, a, b) | Self::Compare(_, a, b) => {
                a.visit_names(out);
                b.visit_names(out);
            }
            Self::Call(_, args) => args.iter().for_each(|a| a.visit_names(out)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Evaluates a tree with names looked up in `vars` (for checking the parse).
    fn eval(e: &Expr, vars: &[(&str, f64)]) -> f64 {
        match e {
            Expr::Number(v) => *v,
            Expr::Name { name, .. } => vars
                .iter()
                .find(|(n, _)| n == name)
                .map_or(f64::NAN, |&(_, v)| v),
            Expr::Negate(a) => -eval(a, vars),
            Expr::Binary(op, a, b) => {
                let (a, b) = (eval(a, vars), eval(b, vars));
                match op {
                    BinaryOp::Add => a + b,
                    BinaryOp::Sub => a - b,
                    BinaryOp::Mul => a * b,
                    BinaryOp::Div => a / b,
                    BinaryOp::Pow => a.powf(b),
                }
            }
            Expr::Compare(op, a, b) => f64::from(u8::from(op.holds(eval(a, vars), eval(b, vars)))),
            Expr::Call(f, args) => {
                let x: Vec<f64> = args.iter().map(|a| eval(a, vars)).collect();
                match f {
                    Function::Sqrt => x[0].sqrt(),
                    Function::Exp => x[0].exp(),
                    Function::Log => x[0].ln(),
                    Function::Sin => x[0].sin(),
                    Function::Cos => x[0].cos(),
                    Function::Tan => x[0].tan(),
                    Function::Tanh => x[0].tanh(),
                    Function::Abs => x[0].abs(),
                    Function::Sign => x[0].signum(),
                    Function::Pow => x[0].powf(x[1]),
                    Function::Min => x.iter().copied().fold(f64::INFINITY, f64::min),
                    Function::Max => x.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                    Function::If => {
                        if x[0] != 0.0 {
                            x[1]
                        } else {
                            x[2]
                        }
                    }
                }
            }
        }
    }

    fn value(text: &str) -> f64 {
        eval(&parse(text).expect(text), &[("x", 3.0), ("y", 2.0)])
    }

    #[test]
    fn precedence_and_associativity() {
        assert_eq!(value("-2^2"), -4.0);
        assert_eq!(value("(-2)^2"), 4.0);
        assert_eq!(value("2^3^2"), 512.0);
        assert_eq!(value("2^-1"), 0.5);
        assert_eq!(value("1 - 2 - 3"), -4.0);
        assert_eq!(value("8 / 4 / 2"), 1.0);
        assert_eq!(value("1 + 2 * 3"), 7.0);
        assert_eq!(value("-x * y"), -6.0);
        assert_eq!(value("2 * -x"), -6.0);
        assert_eq!(value("x - -y"), 5.0);
        assert_eq!(value("+x"), 3.0);
        assert_eq!(value("-x^2 + y"), -7.0);
    }

    #[test]
    fn numbers() {
        assert_eq!(value("1e-5"), 1e-5);
        assert_eq!(value("6.32E+3"), 6320.0);
        assert_eq!(value(".5"), 0.5);
        assert_eq!(value("2."), 2.0);
        assert_eq!(value("pi"), std::f64::consts::PI);
        for bad in ["1e", "1e+", "1.2.3", "2x", "1e999"] {
            assert!(parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn functions_and_conditionals() {
        assert_eq!(value("sqrt(4) + exp(0) + log(1)"), 3.0);
        assert_eq!(value("min(x, y, 1)"), 1.0);
        assert_eq!(value("max(x, y)"), 3.0);
        assert_eq!(value("pow(y, 3)"), 8.0);
        assert_eq!(value("if(x > y, 10, 20)"), 10.0);
        assert_eq!(value("if(x <= y, 10, 20)"), 20.0);
        assert_eq!(value("if(x == 3, 1, 0) + if(x != 3, 1, 0)"), 1.0);
        assert_eq!(value("sign(-x) * abs(-y)"), -2.0);
        assert_eq!(value("tanh(0) + sin(0) + cos(0) + tan(0)"), 1.0);
    }

    #[test]
    fn errors_say_what_and_where() {
        let e = parse("x + * y").expect_err("refused");
        assert_eq!(e.position, 5);
        assert!(e.message.contains("'*'"), "{e}");
        let e = parse("foo(x)").expect_err("refused");
        assert_eq!(
            (e.message.as_str(), e.position),
            ("unknown function 'foo'", 1)
        );
        let e = parse("pow(x)").expect_err("refused");
        assert!(e.message.contains("takes 2 arguments, got 1"), "{e}");
        let e = parse("sqrt").expect_err("refused");
        assert!(e.message.contains("parentheses"), "{e}");
        let e = parse("(x + y").expect_err("refused");
        assert_eq!(e.position, 7);
        let e = parse("x < y < 3").expect_err("refused");
        assert!(e.message.contains("chain"), "{e}");
        let e = parse("x $ y").expect_err("refused");
        assert_eq!(e.position, 3);
        assert!(parse("").is_err());
        assert!(parse("x y").is_err());
        assert_eq!(parse("x + y").map(|e| e.names().len()), Ok(2));
    }

    #[test]
    fn nesting_is_bounded() {
        let deep = format!(
            "{}x{}",
            "(".repeat(MAX_NESTING + 1),
            ")".repeat(MAX_NESTING + 1)
        );
        assert!(
            parse(&deep)
                .expect_err("refused")
                .message
                .contains("nesting")
        );
        let ok = format!(
            "{}x{}",
            "(".repeat(MAX_NESTING - 1),
            ")".repeat(MAX_NESTING - 1)
        );
        assert!(parse(&ok).is_ok());
        assert!(parse(&"-".repeat(10_000)).is_err());
        assert!(parse(&"2^".repeat(10_000)).is_err());
    }

    #[test]
    fn names_are_checked() {
        assert!(is_valid_name("h_1") && is_valid_name("_x") && !is_valid_name("1x"));
        assert!(!is_valid_name("") && !is_valid_name("a-b"));
        assert!(is_reserved("pi") && is_reserved("if") && !is_reserved("rf"));
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
            let _ = parse(&text);
        }

        #[test]
        fn arbitrary_operator_soup_never_panics(text in "[-+*/^()0-9.eE,<>=! xyif]{0,300}") {
            let _ = parse(&text);
        }
    }
}
