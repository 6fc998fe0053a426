//! The 69 parameters of the Wahlström & Eriksson (2011) model, as distributed with the original
//! Simulink model (`parameterData.mat`, 12 Feb 2010; docs/diesel-model.md §9), in SI units unless
//! the field says otherwise.
//!
//! The model's own units are kept where its correlations were fitted in them: engine speed in rpm
//! (η_vol, friction), actuator positions in % (f_egr, f_vgt), fuel in mg/cycle/cylinder.

/// Every parameter of the mean-value model. Field names follow `parameterData.mat`.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameters {
    /// cp of air [J/(kg K)].
    pub c_pa: f64,
    /// cv of air [J/(kg K)].
    pub c_va: f64,
    /// Gas constant of air [J/(kg K)].
    pub r_a: f64,
    /// Ratio of specific heats of air \[-\].
    pub gamma_a: f64,
    /// cp of exhaust gas [J/(kg K)].
    pub c_pe: f64,
    /// cv of exhaust gas [J/(kg K)] (unused by the equations).
    pub c_ve: f64,
    /// Gas constant of exhaust gas [J/(kg K)].
    pub r_e: f64,
    /// Ratio of specific heats of exhaust gas \[-\].
    pub gamma_e: f64,
    /// Ratio of specific heats in the cylinder (torque model only) \[-\].
    pub gamma_cyl: f64,
    /// Ambient temperature (before the compressor) \[K\].
    pub t_amb: f64,
    /// Ambient pressure (before the compressor, and after the turbine) \[Pa\].
    pub p_amb: f64,
    /// Intake manifold temperature (constant: ideal intercooler and EGR cooler) \[K\].
    pub t_im: f64,
    /// Intake manifold volume \[m³\].
    pub v_im: f64,
    /// Exhaust manifold volume \[m³\].
    pub v_em: f64,
    /// Initial intake manifold pressure \[Pa\].
    pub p_im_init: f64,
    /// Initial exhaust manifold pressure \[Pa\].
    pub p_em_init: f64,
    /// Compression ratio \[-\].
    pub r_c: f64,
    /// Total displacement volume \[m³\].
    pub v_d: f64,
    /// Number of cylinders \[-\].
    pub n_cyl: f64,
    /// Heating value of the fuel \[J/kg\].
    pub q_hv: f64,
    /// Stoichiometric air/fuel ratio \[-\].
    pub af_s: f64,
    /// Oxygen mass fraction of air \[-\].
    pub x_oc: f64,
    /// Volumetric efficiency `η_vol = c_vol\[0\] √p_im + c_vol\[1\] √n_e + c_vol\[2\]`
    /// [Pa^-½, rpm^-½, -].
    pub c_vol: [f64; 3],
    /// Cylinder-out temperature correction η_sc \[-\].
    pub eta_sc: f64,
    /// Fraction of the heat released at constant volume \[-\].
    pub x_cv: f64,
    /// Initial residual gas fraction of the memory loop \[-\].
    pub x_r_init: f64,
    /// Initial temperature at inlet valve closing of the memory loop \[K\].
    pub t_1_init: f64,
    /// Exhaust pipe wall temperature \[K\].
    pub t_w: f64,
    /// Total heat transfer coefficient of the exhaust pipes [W/(m² K)].
    pub h_tot: f64,
    /// Exhaust pipe diameter \[m\].
    pub d_pipe: f64,
    /// Exhaust pipe length \[m\].
    pub l_pipe: f64,
    /// Number of exhaust pipes \[-\].
    pub n_pipe: f64,
    /// Combustion chamber efficiency (torque model) \[-\].
    pub eta_igch: f64,
    /// Friction mean effective pressure polynomial in krpm [bar/krpm², bar/krpm, bar].
    pub c_fric: [f64; 3],
    /// Maximum EGR valve area \[m²\].
    pub a_egrmax: f64,
    /// EGR effective-area polynomial in u_egr [%^-2, %^-1, -].
    pub c_egr: [f64; 3],
    /// Optimal EGR pressure ratio (EGR flow saturates below it) \[-\].
    pub pi_egropt: f64,
    /// EGR actuator transport delay \[s\].
    pub tau_degr: f64,
    /// EGR actuator time constant, first lag \[s\].
    pub tau_egr1: f64,
    /// EGR actuator time constant, second lag \[s\].
    pub tau_egr2: f64,
    /// EGR actuator overshoot gain \[-\].
    pub k_egr: f64,
    /// Initial EGR actuator state \[%\].
    pub u_init_egr: f64,
    /// Initial VGT actuator state \[%\].
    pub u_init_vgt: f64,
    /// Maximum VGT area \[m²\].
    pub a_vgtmax: f64,
    /// Turbine flow exponent K_t \[-\].
    pub k_t: f64,
    /// VGT effective-area ellipse coefficients c_f1, c_f2 \[-\].
    pub c_f: [f64; 2],
    /// VGT effective-area ellipse coefficients c_vgt1, c_vgt2 \[%\].
    pub c_vgt: [f64; 2],
    /// VGT actuator time constant \[s\].
    pub tau_vgt: f64,
    /// VGT actuator transport delay \[s\].
    pub tau_dvgt: f64,
    /// Turbine blade radius \[m\].
    pub r_t: f64,
    /// Optimal blade speed ratio \[-\].
    pub bsr_opt: f64,
    /// Maximum turbine efficiency (times mechanical efficiency) \[-\]; replaced by ξ in the case.
    pub eta_tmmax: f64,
    /// Turbine efficiency curvature `c_m = c_m\[0\] (ω − c_m\[1\])^c_m\[2\]`
    /// [(rad/s)^-c_m3, rad/s, -].
    pub c_m: [f64; 3],
    /// Turbine speed below which c_m is linear in ω \[rad/s\].
    pub w_tlin: f64,
    /// c_m at `w_tlin` (slope of the linear branch times `w_tlin − c_m\[1\]`) \[-\].
    pub c_mlin: f64,
    /// Turbocharger inertia \[kg m²\].
    pub j_t: f64,
    /// Initial turbocharger speed \[rad/s\].
    pub omega_t_init: f64,
    /// Compressor blade radius \[m\].
    pub r_c_blade: f64,
    /// Compressor ellipse centre in Ψ_c \[-\].
    pub c_psi2: f64,
    /// Compressor ellipse centre in Φ_c \[-\].
    pub c_phi2: f64,
    /// c_ψ1(ω_t) polynomial (MATLAB `polyval` order) [s², s, -].
    pub c_wpsi: [f64; 3],
    /// c_φ1(ω_t) polynomial (MATLAB `polyval` order) [s², s, -].
    pub c_wphi: [f64; 3],
    /// Compressor efficiency quadratic form Q_c (symmetric, row-major) [s²/kg², s/kg; s/kg, -].
    pub q_c: [f64; 4],
    /// Maximum compressor efficiency \[-\]; replaced by ξ in the case.
    pub eta_cmax: f64,
    /// Compressor flow at maximum efficiency \[kg/s\].
    pub w_copt: f64,
    /// Transformed pressure ratio at maximum efficiency \[-\].
    pub pi_copt: f64,
    /// Pressure-ratio transform exponent `π_c = (Π_c − 1)^c_pi` \[-\].
    pub c_pi: f64,
}

impl Default for Parameters {
    fn default() -> Self {
        Self::wahlstrom_eriksson()
    }
}

impl Parameters {
    /// The published parameter set of Wahlström & Eriksson (Scania 12.74 L, 6 cylinders).
    #[allow(clippy::excessive_precision)]
    pub fn wahlstrom_eriksson() -> Self {
        let p_amb = 101_111.341_463_414_63;
        Self {
            c_pa: 1011.0,
            c_va: 724.0,
            r_a: 287.0,
            gamma_a: 1.396_408_839_779_005_5,
            c_pe: 1332.0,
            c_ve: 1046.0,
            r_e: 286.0,
            gamma_e: 1.273_422_562_141_491_4,
            gamma_cyl: 1.35,
            t_amb: 298.463_621_951_219_6,
            p_amb,
            t_im: 300.618_573_170_731_6,
            v_im: 0.022,
            v_em: 0.02,
            p_im_init: p_amb,
            p_em_init: p_amb,
            r_c: 17.0,
            v_d: 0.012_74,
            n_cyl: 6.0,
            q_hv: 42.9e6,
            af_s: 14.57,
            x_oc: 0.2314,
            c_vol: [
                -2.081_661_984_322_499_6e-4,
                -3.446_515_805_270_059_2e-3,
                1.149_702_102_105_914_4,
            ],
            eta_sc: 1.101_529_462_480_144_2,
            x_cv: 2.337_058_444_192_043_6e-14,
            x_r_init: 0.0,
            t_1_init: 300.641_788_235_294_03,
            t_w: 298.463_621_951_219_6,
            h_tot: 96.275_459_840_191_56,
            d_pipe: 0.1,
            l_pipe: 1.0,
            n_pipe: 2.0,
            eta_igch: 0.689_356_300_414_950_8,
            c_fric: [
                0.972_722_756_898_463_3,
                -0.676_883_030_256_721_8,
                0.598_189_125_972_120_3,
            ],
            a_egrmax: 4.0e-4,
            c_egr: [-1.110_423_799_234_604_3e-4, 1.778_061_228_607_777e-2, 0.0],
            pi_egropt: 0.650_004_048_326_139_6,
            tau_degr: 0.065,
            tau_egr1: 0.05,
            tau_egr2: 0.13,
            k_egr: 1.8,
            u_init_egr: 0.0,
            u_init_vgt: 0.0,
            a_vgtmax: 8.455_767_262_643_882e-4,
            k_t: 2.890_192_661_107_11,
            c_f: [1.947_962_700_438_555_8, -0.776_311_893_286_750_4],
            c_vgt: [126.871_935_722_855_48, 117.144_746_882_307_67],
            tau_vgt: 0.025,
            tau_dvgt: 0.04,
            r_t: 0.04,
            bsr_opt: 0.975_520_316_180_209_2,
            eta_tmmax: 0.818_002_726_891_074,
            c_m: [
                1.356_344_068_109_863_3,
                2_769.209_201_576_691_6,
                0.010_000_098_744_565_608,
            ],
            w_tlin: 2_796.901_293_592_458_4,
            c_mlin: 1.402_147_081_831_250_3,
            j_t: 2.0e-4,
            omega_t_init: 5_235.987_755_982_988,
            r_c_blade: 0.04,
            c_psi2: 0.0,
            c_phi2: 0.0,
            c_wpsi: [
                1.088_205_105_289_869_8e-8,
                -1.731_976_035_967_562_5e-4,
                1.028_616_475_640_862_2,
            ],
            c_wphi: [
                -1.429_778_268_510_973_2e-8,
                -1.549_881_414_550_359_7e-3,
                29.646_172_151_290_827,
            ],
            q_c: [
                3.091_897_768_531_849,
                -2.482_320_138_317_001_5,
                -2.482_320_138_317_001_5,
                2.147_855_962_043_813_3,
            ],
            eta_cmax: 0.736_360_787_972_458_3,
            w_copt: 0.275_337_574_619_592_13,
            pi_copt: 1.045_517_746_825_637,
            c_pi: 0.270_759_473_876_489_9,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c_m_branches_meet_at_w_tlin() {
        let p = Parameters::wahlstrom_eriksson();
        let power = p.c_m[0] * (p.w_tlin - p.c_m[1]).powf(p.c_m[2]);
        assert!(
            (power - p.c_mlin).abs() < 1e-6 * p.c_mlin,
            "{power} vs {}",
            p.c_mlin
        );
    }

    #[test]
    fn egr_area_vertex_is_near_eighty_percent() {
        let p = Parameters::wahlstrom_eriksson();
        let vertex = -p.c_egr[1] / (2.0 * p.c_egr[0]);
        assert!((vertex - 80.06).abs() < 0.01, "{vertex}");
        let f = p.c_egr[0] * vertex * vertex + p.c_egr[1] * vertex + p.c_egr[2];
        assert!((f - 0.7117).abs() < 1e-4, "{f}");
    }
}
