//! A compiled expression list: a flat sequence of instructions, each writing one register,
//! evaluated over any [`Scalar`] so that `f64` gives values and `Dual64` exact derivatives
//! through the very same instructions.
//!
//! Compilation resolves every name (inputs, ξ, states, constants, `let`s), folds constant
//! sub-expressions, turns constant integer powers into `powi` and compiles each `let` once, and
//! only the `let`s a tape's targets need.

use std::collections::HashMap;

use super::expr::{BinaryOp, Comparison, Expr, Function};
use crate::Scalar;

/// What a name in an expression stands for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Symbol {
    /// Design input `u[i]` (a plain number: designs are not differentiated).
    Input(usize),
    /// Element `ξ[i]`.
    Xi(usize),
    /// State `x[i]`.
    State(usize),
    /// A named constant.
    Constant(f64),
    /// The `i`-th `let` definition.
    Let(usize),
}

/// One instruction; operands are earlier registers.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Const(f64),
    Input(u32),
    Xi(u32),
    State(u32),
    Neg(u32),
    /// `a + c`, `a * c`, `a / c`, `c - a` with a constant `c` (one scalar-by-number operation)
    AddC(u32, f64),
    MulC(u32, f64),
    DivC(u32, f64),
    RSubC(f64, u32),
    Add(u32, u32),
    Sub(u32, u32),
    Mul(u32, u32),
    Div(u32, u32),
    PowI(u32, i32),
    PowF(u32, f64),
    Pow(u32, u32),
    Unary(Function, u32),
    Min(u32, u32),
    Max(u32, u32),
    Compare(Comparison, u32, u32),
    If(u32, u32, u32),
}

impl Op {
    fn operands(&self) -> Vec<u32> {
        match *self {
            Op::Neg(a)
            | Op::Unary(_, a)
            | Op::PowI(a, _)
            | Op::PowF(a, _)
            | Op::AddC(a, _)
            | Op::MulC(a, _)
            | Op::DivC(a, _)
            | Op::RSubC(_, a) => vec![a],
            Op::Add(a, b)
            | Op::Sub(a, b)
            | Op::Mul(a, b)
            | Op::Div(a, b)
            | Op::Pow(a, b)
            | Op::Min(a, b)
            | Op::Max(a, b)
            | Op::Compare(_, a, b) => vec![a, b],
            Op::If(c, a, b) => vec![c, a, b],
            Op::Const(_) | Op::Input(_) | Op::Xi(_) | Op::State(_) => vec![],
        }
    }

    fn renumbered(self, to: &[u32]) -> Self {
        let m = |r: u32| to[r as usize];
        match self {
            Op::Neg(a) => Op::Neg(m(a)),
            Op::AddC(a, c) => Op::AddC(m(a), c),
            Op::MulC(a, c) => Op::MulC(m(a), c),
            Op::DivC(a, c) => Op::DivC(m(a), c),
            Op::RSubC(c, a) => Op::RSubC(c, m(a)),
            Op::Unary(f, a) => Op::Unary(f, m(a)),
            Op::PowI(a, n) => Op::PowI(m(a), n),
            Op::PowF(a, e) => Op::PowF(m(a), e),
            Op::Add(a, b) => Op::Add(m(a), m(b)),
            Op::Sub(a, b) => Op::Sub(m(a), m(b)),
            Op::Mul(a, b) => Op::Mul(m(a), m(b)),
            Op::Div(a, b) => Op::Div(m(a), m(b)),
            Op::Pow(a, b) => Op::Pow(m(a), m(b)),
            Op::Min(a, b) => Op::Min(m(a), m(b)),
            Op::Max(a, b) => Op::Max(m(a), m(b)),
            Op::Compare(c, a, b) => Op::Compare(c, m(a), m(b)),
            Op::If(c, a, b) => Op::If(m(c), m(a), m(b)),
            leaf @ (Op::Const(_) | Op::Input(_) | Op::Xi(_) | Op::State(_)) => leaf,
        }
    }
}

/// A compiled list of expressions sharing their `let`s.
#[derive(Debug, Clone, PartialEq)]
pub struct Tape {
    ops: Vec<Op>,
    targets: Vec<u32>,
}

/// Why a tape cannot be compiled.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CompileError {
    /// A name that resolves to nothing.
    #[error("unknown name '{name}' at {position}")]
    UnknownName {
        /// The name.
        name: String,
        /// Where (1-based character).
        position: usize,
    },
    /// A `let` that refers to itself, directly or not.
    #[error("'{name}' is defined in terms of itself")]
    Cycle {
        /// The `let`.
        name: String,
    },
    /// More instructions than allowed.
    #[error("more than {limit} instructions")]
    TooLong {
        /// The limit.
        limit: usize,
    },
}

struct Compiler<'a> {
    ops: Vec<Op>,
    /// The value of each constant register (NaN elsewhere), for folding.
    values: Vec<f64>,
    lets: &'a [(String, Expr)],
    resolve: &'a dyn Fn(&str) -> Option<Symbol>,
    let_registers: HashMap<usize, u32>,
    in_progress: Vec<usize>,
    limit: usize,
}

impl Compiler<'_> {
    fn push(&mut self, op: Op) -> Result<u32, CompileError> {
        if self.ops.len() >= self.limit {
            return Err(CompileError::TooLong { limit: self.limit });
        }
        self.values.push(match op {
            Op::Const(v) => v,
            _ => f64::NAN,
        });
        self.ops.push(op);
        Ok((self.ops.len() - 1) as u32)
    }

    fn constant_of(&self, r: u32) -> Option<f64> {
        match self.ops[r as usize] {
            Op::Const(v) => Some(v),
            _ => None,
        }
    }

    /// Pushes `op`, or its value when every operand is a constant.
    fn fold(&mut self, op: Op) -> Result<u32, CompileError> {
        let operands = op.operands();
        if !operands.is_empty() && operands.iter().all(|&r| self.constant_of(r).is_some()) {
            let v = apply::<f64>(&op, &self.values, &[], &[], &[]);
            return self.push(Op::Const(v));
        }
        self.push(op)
    }

    fn compile(&mut self, e: &Expr) -> Result<u32, CompileError> {
        match e {
            Expr::Number(v) => self.push(Op::Const(*v)),
            Expr::Name { name, position } => match (self.resolve)(name) {
                Some(Symbol::Input(i)) => self.push(Op::Input(i as u32)),
                Some(Symbol::Xi(i)) => self.push(Op::Xi(i as u32)),
                Some(Symbol::State(i)) => self.push(Op::State(i as u32)),
                Some(Symbol::Constant(v)) => self.push(Op::Const(v)),
                Some(Symbol::Let(i)) => self.compile_let(i),
                None => Err(CompileError::UnknownName {
                    name: name.clone(),
                    position: *position,
                }),
            },
            Expr::Negate(a) => {
                let a = self.compile(a)?;
                self.fold(Op::Neg(a))
            }
            Expr::Binary(op, a, b) => {
                let a = self.compile(a)?;
                let b = self.compile(b)?;
                let op = match (op, self.constant_of(a), self.constant_of(b)) {
                    // both constant: folded below
                    (_, Some(_), Some(_)) | (BinaryOp::Pow, _, _) => match op {
                        BinaryOp::Add => Op::Add(a, b),
                        BinaryOp::Sub => Op::Sub(a, b),
                        BinaryOp::Mul => Op::Mul(a, b),
                        BinaryOp::Div => Op::Div(a, b),
                        BinaryOp::Pow => self.power(a, b),
                    },
                    (BinaryOp::Add, _, Some(c)) => Op::AddC(a, c),
                    (BinaryOp::Add, Some(c), _) => Op::AddC(b, c),
                    (BinaryOp::Sub, _, Some(c)) => Op::AddC(a, -c),
                    (BinaryOp::Sub, Some(c), _) => Op::RSubC(c, b),
                    (BinaryOp::Mul, _, Some(c)) => Op::MulC(a, c),
                    (BinaryOp::Mul, Some(c), _) => Op::MulC(b, c),
                    (BinaryOp::Div, _, Some(c)) => Op::DivC(a, c),
                    (BinaryOp::Add, None, None) => Op::Add(a, b),
                    (BinaryOp::Sub, None, None) => Op::Sub(a, b),
                    (BinaryOp::Mul, None, None) => Op::Mul(a, b),
                    (BinaryOp::Div, _, None) => Op::Div(a, b),
                };
                self.fold(op)
            }
            Expr::Compare(c, a, b) => {
                let a = self.compile(a)?;
                let b = self.compile(b)?;
                self.fold(Op::Compare(*c, a, b))
            }
            Expr::Call(f, args) => {
                let regs = args
                    .iter()
                    .map(|a| self.compile(a))
                    .collect::<Result<Vec<u32>, _>>()?;
                match f {
                    Function::Pow => {
                        let op = self.power(regs[0], regs[1]);
                        self.fold(op)
                    }
                    Function::Min | Function::Max => {
                        let mut acc = regs[0];
                        for &r in &regs[1..] {
                            let op = if *f == Function::Min {
                                Op::Min(acc, r)
                            } else {
                                Op::Max(acc, r)
                            };
                            acc = self.fold(op)?;
                        }
                        Ok(acc)
                    }
                    Function::If => self.fold(Op::If(regs[0], regs[1], regs[2])),
                    unary => self.fold(Op::Unary(*unary, regs[0])),
                }
            }
        }
    }

    /// `a ^ b`: `powi` for a constant integer exponent, `powf` for another constant.
    fn power(&self, a: u32, b: u32) -> Op {
        match self.constant_of(b) {
            Some(e) if e.fract() == 0.0 && e.abs() <= f64::from(i32::MAX) => Op::PowI(a, e as i32),
            Some(e) => Op::PowF(a, e),
            None => Op::Pow(a, b),
        }
    }

    fn compile_let(&mut self, i: usize) -> Result<u32, CompileError> {
        if let Some(&r) = self.let_registers.get(&i) {
            return Ok(r);
        }
        let (name, expr) = &self.lets[i];
        if self.in_progress.contains(&i) {
            return Err(CompileError::Cycle { name: name.clone() });
        }
        self.in_progress.push(i);
        let r = self.compile(expr)?;
        self.in_progress.pop();
        self.let_registers.insert(i, r);
        Ok(r)
    }
}

/// The value of one instruction from the registers computed so far.
#[inline]
fn apply<D: Scalar>(op: &Op, regs: &[D], x: &[D], u: &[f64], xi: &[D]) -> D {
    let r = |i: u32| regs[i as usize];
    match *op {
        Op::Const(v) => D::constant(v),
        Op::Input(i) => D::constant(u[i as usize]),
        Op::Xi(i) => xi[i as usize],
        Op::State(i) => x[i as usize],
        Op::Neg(a) => -r(a),
        Op::AddC(a, c) => r(a) + c,
        Op::MulC(a, c) => r(a) * c,
        Op::DivC(a, c) => r(a) / c,
        Op::RSubC(c, a) => -r(a) + c,
        Op::Add(a, b) => r(a) + r(b),
        Op::Sub(a, b) => r(a) - r(b),
        Op::Mul(a, b) => r(a) * r(b),
        Op::Div(a, b) => r(a) / r(b),
        Op::PowI(a, n) => r(a).powi(n),
        Op::PowF(a, e) => r(a).powf(e),
        // exp(b ln a) in every scalar type, so values and derivatives agree (NaN for a < 0)
        Op::Pow(a, b) => (r(b) * r(a).ln()).exp(),
        Op::Unary(f, a) => {
            let v = r(a);
            match f {
                Function::Sqrt => v.sqrt(),
                Function::Exp => v.exp(),
                Function::Log => v.ln(),
                Function::Sin => v.sin(),
                Function::Cos => v.cos(),
                Function::Tan => v.tan(),
                Function::Tanh => v.tanh(),
                Function::Abs => v.abs(),
                Function::Sign => D::constant(sign(v.value())),
                // the parser sends the others elsewhere
                Function::Pow | Function::Min | Function::Max | Function::If => {
                    D::constant(f64::NAN)
                }
            }
        }
        Op::Min(a, b) => {
            if r(a).value() <= r(b).value() {
                r(a)
            } else {
                r(b)
            }
        }
        Op::Max(a, b) => {
            if r(a).value() >= r(b).value() {
                r(a)
            } else {
                r(b)
            }
        }
        Op::Compare(c, a, b) => {
            D::constant(f64::from(u8::from(c.holds(r(a).value(), r(b).value()))))
        }
        Op::If(c, a, b) => {
            if r(c).value() != 0.0 {
                r(a)
            } else {
                r(b)
            }
        }
    }
}

fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl Tape {
    /// Compiles `targets` (with the `lets` they use, each once) into one tape of at most
    /// `limit` instructions.
    ///
    /// # Errors
    /// [`CompileError`] for a name that resolves to nothing, a `let` defined in terms of
    /// itself, or a tape over `limit`.
    pub fn compile(
        targets: &[&Expr],
        lets: &[(String, Expr)],
        resolve: &dyn Fn(&str) -> Option<Symbol>,
        limit: usize,
    ) -> Result<Self, CompileError> {
        let mut c = Compiler {
            ops: Vec::new(),
            values: Vec::new(),
            lets,
            resolve,
            let_registers: HashMap::new(),
            in_progress: Vec::new(),
            limit,
        };
        let targets = targets
            .iter()
            .map(|e| c.compile(e))
            .collect::<Result<Vec<u32>, _>>()?;
        Ok(Self::without_dead_code(c.ops, targets))
    }

    /// Keeps only the instructions the targets depend on (folding leaves its operands behind).
    fn without_dead_code(ops: Vec<Op>, targets: Vec<u32>) -> Self {
        let mut live = vec![false; ops.len()];
        for &t in &targets {
            live[t as usize] = true;
        }
        for i in (0..ops.len()).rev() {
            if live[i] {
                for r in ops[i].operands() {
                    live[r as usize] = true;
                }
            }
        }
        let mut renumbered = vec![0u32; ops.len()];
        let mut kept = Vec::with_capacity(ops.len());
        for (i, op) in ops.into_iter().enumerate() {
            if live[i] {
                renumbered[i] = kept.len() as u32;
                kept.push(op.renumbered(&renumbered));
            }
        }
        Self {
            ops: kept,
            targets: targets.iter().map(|&t| renumbered[t as usize]).collect(),
        }
    }

    /// Number of instructions.
    pub fn len(&self) -> usize {
        self.ops.len()
    }

    /// Whether the tape has no instructions.
    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }

    /// Number of target values.
    pub fn targets(&self) -> usize {
        self.targets.len()
    }

    /// Evaluates every target into `out`, using `regs` as scratch (grown as needed).
    pub fn eval<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], regs: &mut Vec<D>, out: &mut [D]) {
        regs.clear();
        regs.reserve(self.ops.len());
        for op in &self.ops {
            let v = apply(op, regs, x, u, xi);
            regs.push(v);
        }
        for (o, &t) in out.iter_mut().zip(&self.targets) {
            *o = regs[t as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::expr::parse;
    use super::*;
    use num_dual::Dual64;

    fn resolver(name: &str) -> Option<Symbol> {
        match name {
            "u" => Some(Symbol::Input(0)),
            "a" => Some(Symbol::Xi(0)),
            "b" => Some(Symbol::Xi(1)),
            "h" => Some(Symbol::State(0)),
            "g" => Some(Symbol::Constant(9.81)),
            "q" => Some(Symbol::Let(0)),
            "r" => Some(Symbol::Let(1)),
            _ => None,
        }
    }

    fn tape(targets: &[&str], lets: &[(&str, &str)]) -> Tape {
        let lets: Vec<(String, Expr)> = lets
            .iter()
            .map(|(n, e)| (n.to_string(), parse(e).expect("parses")))
            .collect();
        let exprs: Vec<Expr> = targets.iter().map(|t| parse(t).expect("parses")).collect();
        let refs: Vec<&Expr> = exprs.iter().collect();
        Tape::compile(&refs, &lets, &resolver, 1000).expect("compiles")
    }

    #[test]
    fn values_and_exact_derivatives() {
        let t = tape(&["a * sqrt(2 * g * h) + u", "q ^ 2 / b"], &[("q", "a - h")]);
        let (x, u, xi) = ([0.5], [3.0], [2.0, 4.0]);
        let mut out = [0.0; 2];
        t.eval(&x, &u, &xi, &mut Vec::new(), &mut out);
        assert_eq!(out[0], 2.0 * (2.0f64 * 9.81 * 0.5).sqrt() + 3.0);
        assert_eq!(out[1], 1.5f64.powi(2) / 4.0);
        // d/da of both targets
        let xd = [Dual64::from_re(0.5)];
        let xid = [Dual64::new(2.0, 1.0), Dual64::from_re(4.0)];
        let mut outd = [Dual64::from_re(0.0); 2];
        t.eval(&xd, &u, &xid, &mut Vec::new(), &mut outd);
        assert_eq!(outd[0].eps, (2.0f64 * 9.81 * 0.5).sqrt());
        assert_eq!(outd[1].eps, 2.0 * 1.5 / 4.0);
    }

    #[test]
    fn constants_fold_and_lets_compile_once() {
        // 2 * g * 3 folds into one constant addition; q is used twice but compiled once
        let t = tape(&["2 * g * 3 + q + q"], &[("q", "a * h")]);
        assert_eq!(t.len(), 3 + 1 + 1, "{t:?}");
        let mut out = [0.0];
        t.eval(&[2.0], &[0.0], &[5.0, 0.0], &mut Vec::new(), &mut out);
        assert_eq!(out[0], 2.0 * 9.81 * 3.0 + 20.0);
        // an unused let is not compiled
        assert_eq!(tape(&["h"], &[("q", "a * h"), ("r", "q")]).len(), 1);
    }

    #[test]
    fn branches_and_selections_carry_the_selected_derivative() {
        let t = tape(
            &[
                "if(h > 0, sqrt(h), 0)",
                "min(a, b)",
                "max(a, b)",
                "sign(a) * abs(h)",
            ],
            &[],
        );
        let xid = [Dual64::new(2.0, 1.0), Dual64::new(4.0, 0.0)];
        let mut out = [Dual64::from_re(0.0); 4];
        t.eval(
            &[Dual64::new(-1.0, 1.0)],
            &[0.0],
            &xid,
            &mut Vec::new(),
            &mut out,
        );
        assert_eq!((out[0].re, out[0].eps), (0.0, 0.0));
        assert_eq!((out[1].re, out[1].eps), (2.0, 1.0));
        assert_eq!((out[2].re, out[2].eps), (4.0, 0.0));
        assert_eq!((out[3].re, out[3].eps), (1.0, -1.0));
    }

    #[test]
    fn powers_are_exact_for_negative_bases_with_integer_exponents() {
        let t = tape(&["h ^ 3", "h ^ -2", "pow(h, 0.5)", "h ^ a"], &[]);
        let mut out = [0.0; 4];
        t.eval(&[-2.0], &[0.0], &[2.0, 0.0], &mut Vec::new(), &mut out);
        assert_eq!(out[0], -8.0);
        assert_eq!(out[1], 0.25);
        assert!(out[2].is_nan());
        assert!(
            out[3].is_nan(),
            "x^y with a variable exponent is exp(y ln x)"
        );
    }

    #[test]
    fn unknown_names_cycles_and_length_are_errors() {
        let lets = vec![
            ("q".to_string(), parse("r + 1").expect("parses")),
            ("r".to_string(), parse("q").expect("parses")),
        ];
        let e = parse("q").expect("parses");
        assert!(matches!(
            Tape::compile(&[&e], &lets, &resolver, 100),
            Err(CompileError::Cycle { .. })
        ));
        let e = parse("1 + zz").expect("parses");
        assert_eq!(
            Tape::compile(&[&e], &[], &resolver, 100),
            Err(CompileError::UnknownName {
                name: "zz".into(),
                position: 5
            })
        );
        let e = parse("h + h + h + h").expect("parses");
        assert_eq!(
            Tape::compile(&[&e], &[], &resolver, 4),
            Err(CompileError::TooLong { limit: 4 })
        );
    }
}
