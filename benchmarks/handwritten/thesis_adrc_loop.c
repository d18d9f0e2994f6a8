/* The thesis closed loop with ADRC, written by hand in plain C: the baseline of issue #11.
 *
 * The same model and the same numeric scheme as pneumodel's generated loop for the thesis
 * preset (scenario "free", relay driver with threshold 0, eso_input "commanded", impedance
 * form "printed", independent pressure split): per controller sample the impedance module,
 * the exact-ZOH ESO and the ADRC law per chamber, the relay, then `substeps` classical RK4
 * steps of the plant with the valve modes held, each followed by the end-stop projection.
 * Written the way a person would write it: only the open port's flow law is evaluated (a
 * closed chamber costs no flow evaluation), and the power r^((k-1)/k) is computed once per
 * flow evaluation as exp((k-1)/k log r) only on the subsonic branch.
 *
 * Parameters come in as an array (see PAR_* below, filled by bench_handwritten.py from the
 * package's preset and derived constants), so the numbers are the package's, not retyped.
 * The function returns the end state and fills per-sample x (optional) and the on-switch
 * counts of the four valves.
 */
#include <math.h>
#include <stddef.h>

enum {
    PAR_MASS, PAR_BETA, PAR_FC, PAR_PATM, PAR_PS, PAR_STROKE, PAR_XINACT, PAR_KOBJ, PAR_XOBJ,
    PAR_KT, PAR_MT, PAR_BT, PAR_PSUM, PAR_KGAS,
    PAR_A1, PAR_A2, PAR_AP, PAR_KRT, PAR_C1, PAR_C2, PAR_PCR, PAR_KM1K, PAR_PSILIN,
    PAR_FLOWC, PAR_WALL, PAR_TS, PAR_OMC, PAR_BHAT1, PAR_BHAT2, PAR_L1, PAR_L2, PAR_DELTA,
    N_PAR
};

#define R_LIN 0.999

static double psi(double r, const double *p) {
    if (r <= p[PAR_PCR]) return p[PAR_C1];
    if (r <= R_LIN) {
        double y = exp(p[PAR_KM1K] * log(r));
        return p[PAR_C2] * r / y * sqrt(1.0 - y);
    }
    return p[PAR_PSILIN] * (1.0 - r) / (1.0 - R_LIN);
}

/* Mass flow into a chamber at pressure pc for a valve-pair mode (+1 charge, -1 exhaust). */
static double chamber_flow(int mode, double pc, const double *p) {
    if (mode == 0) return 0.0;
    double pa = mode > 0 ? p[PAR_PS] : pc, pb = mode > 0 ? pc : p[PAR_PATM];
    double q;
    if (pa >= pb) q = p[PAR_FLOWC] * pa * psi(pb / pa, p);
    else q = -p[PAR_FLOWC] * pb * psi(pa / pb, p);
    return mode * q;
}

static double sgn(double v) { return (v > 0) - (v < 0); }

static void rhs(const double *s, int m1, int m2, const double *p, double *ds) {
    double x = s[0], v = s[1], p1 = s[2], p2 = s[3];
    double V1 = p[PAR_A1] * (x + p[PAR_XINACT]);
    double V2 = p[PAR_A2] * (p[PAR_STROKE] - x + p[PAR_XINACT]);
    double q1 = chamber_flow(m1, p1, p), q2 = chamber_flow(m2, p2, p);
    double f_wall = (p[PAR_WALL] != 0.0 && x > p[PAR_XOBJ]) ?
        p[PAR_KOBJ] * (x - p[PAR_XOBJ]) : 0.0;
    double net = p1 * p[PAR_A1] - p2 * p[PAR_A2] - p[PAR_PATM] * p[PAR_AP] - p[PAR_BETA] * v
        - p[PAR_FC] * sgn(v) - f_wall;
    ds[0] = v;
    ds[1] = net / p[PAR_MASS];
    ds[2] = (p[PAR_KRT] * q1 - p[PAR_KGAS] * p1 * (p[PAR_A1] * v)) / V1;
    ds[3] = (p[PAR_KRT] * q2 - p[PAR_KGAS] * p2 * (-p[PAR_A2] * v)) / V2;
}

static double clampd(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* Run n samples from the state s[4] and ESO state eso[6] = (z1_1, z2_1, u_1, z1_2, z2_2, u_2)
 * with the step reference x_ref[k]; x_out (may be NULL) gets x at each sample; counts[4]
 * gets the off->on transitions of V1..V4 (the valve states before the run: modes m_prev). */
void thesis_adrc_loop(double *s, double *eso, const double *x_ref, long n, int substeps,
                      const double *p, double *x_out, long *counts, int *m_prev) {
    const double ts = p[PAR_TS], h = ts / substeps;
    const double a_mt = p[PAR_MASS] / p[PAR_MT];
    const double bhat[2] = {p[PAR_BHAT1], p[PAR_BHAT2]};
    int prev1 = m_prev[0], prev2 = m_prev[1];
    for (long k = 0; k < n; ++k) {
        double x = s[0], v = s[1];
        if (x_out) x_out[k] = x;
        double f_l = (p[PAR_WALL] != 0.0 && x > p[PAR_XOBJ]) ?
            p[PAR_KOBJ] * (x - p[PAR_XOBJ]) : 0.0;
        double target = f_l - p[PAR_BT] * v - p[PAR_KT] * (x - x_ref[k]);
        double f_d = a_mt * target + p[PAR_BETA] * v + p[PAR_FC] * sgn(v) + f_l;
        double p1d = (f_d + p[PAR_PATM] * p[PAR_AP] + p[PAR_PSUM] * p[PAR_A2])
            / (p[PAR_A1] + p[PAR_A2]);
        double pd[2] = {clampd(p1d, p[PAR_PATM], p[PAR_PS]),
                        clampd(p[PAR_PSUM] - p1d, p[PAR_PATM], p[PAR_PS])};
        int modes[2];
        for (int i = 0; i < 2; ++i) {
            double *z = eso + 3 * i;
            double pred = z[0] + ts * (z[1] + bhat[i] * z[2]);
            double innov = s[2 + i] - pred;
            z[0] = pred + p[PAR_L1] * innov;
            z[1] = z[1] + p[PAR_L2] * innov;
            double u = (-z[1] + p[PAR_OMC] * (pd[i] - z[0])) / bhat[i];
            z[2] = u;
            modes[i] = u > p[PAR_DELTA] ? 1 : (u < -p[PAR_DELTA] ? -1 : 0);
        }
        counts[0] += modes[0] > 0 && !(prev1 > 0);
        counts[1] += modes[0] < 0 && !(prev1 < 0);
        counts[2] += modes[1] > 0 && !(prev2 > 0);
        counts[3] += modes[1] < 0 && !(prev2 < 0);
        prev1 = modes[0];
        prev2 = modes[1];
        for (int j = 0; j < substeps; ++j) {
            double k1[4], k2[4], k3[4], k4[4], y[4];
            rhs(s, modes[0], modes[1], p, k1);
            for (int i = 0; i < 4; ++i) y[i] = s[i] + h / 2 * k1[i];
            rhs(y, modes[0], modes[1], p, k2);
            for (int i = 0; i < 4; ++i) y[i] = s[i] + h / 2 * k2[i];
            rhs(y, modes[0], modes[1], p, k3);
            for (int i = 0; i < 4; ++i) y[i] = s[i] + h * k3[i];
            rhs(y, modes[0], modes[1], p, k4);
            for (int i = 0; i < 4; ++i)
                s[i] = s[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
            if (s[0] < 0) { s[0] = 0; if (s[1] < 0) s[1] = 0; }
            else if (s[0] > p[PAR_STROKE]) { s[0] = p[PAR_STROKE]; if (s[1] > 0) s[1] = 0; }
        }
    }
    m_prev[0] = prev1;
    m_prev[1] = prev2;
}
