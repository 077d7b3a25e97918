/* The native kernel's structs, each declared once, as lists of fields.
 *
 * native.c defines the structs from these lists (and exports their layout,
 * modarm_layout); native.py builds its ctypes mirrors from the same lists by reading
 * this file, and checks them against modarm_layout when it loads the kernel: a field
 * added, removed or reordered here changes both sides, and one written on one side only
 * cannot load.  (MuJoCo's mjxmacro.h is the model: one list, many uses.)
 *
 * Every field is 8 bytes: F_I(name) an int64_t, F_D(name) a double, F_P(type, name) a
 * pointer of the C type given, F_S(type, name) a struct of an earlier list.
 */

/* An assembly: the gather of every piece's coordinates, the compiled calls (5 pointers
 * each), the contact gates, the scatter of gradients and Hessians, one strut-pair set. */
#define MODARM_ASM_FIELDS(F_I, F_D, F_P, F_S)                                                   \
    F_I(n)                                 /* arm coordinates */                          \
    F_I(n_sel) F_P(const int64_t *, sel_rows) F_P(const int64_t *, sel_cols)                 \
    F_I(n_rest) F_P(const int64_t *, rest_rows) F_P(const double *, rest_const)              \
    F_P(double *, rest_acc)                                                              \
    F_I(n_terms) F_P(const int64_t *, term_slot) F_P(const int64_t *, term_cols)            \
    F_P(const double *, term_coef) F_P(double *, Q)                                        \
    F_I(n_calls) F_P(void *const *, calls)              /* pieces always evaluated */      \
    F_I(n_gate_calls) F_P(void *const *, gate_calls)    /* distance tests of gated ones */ \
    F_I(n_gated) F_P(const int64_t *, gated_piece)      /* piece index of each gated one */\
    F_P(double *const *, gated_value)                 /* its test value (> 0: evaluate) */\
    F_P(void *const *, gated_calls)                                                      \
    F_I(n_pieces) F_P(double *, U_pieces)                                                  \
    /* scatter: segment 0 the pieces always evaluated, segment 1 + j gated piece j */ \
    F_P(const int64_t *, g_from) F_P(const int64_t *, g_to) F_P(const double *, g_w)       \
    F_P(const int64_t *, g_seg)                                                          \
    F_P(const int64_t *, h_from) F_P(const int64_t *, h_to) F_P(const double *, h_w)       \
    F_P(const int64_t *, h_seg)                                                          \
    F_P(const double *, G_pieces) F_P(const double *, H_pieces)                           \
    /* outputs: U (1), G (n), H (n * n, row-major), the gated pieces evaluated */     \
    F_P(double *, U) F_P(double *, G) F_P(double *, H) F_P(int64_t *, active) F_I(n_active)    \
    F_I(evaluations)                                                                     \
    /* one set of strut pairs (n_pairs 0: none): the gather Z (12 per pair), every    \
     * pair's distance in one call, the penalty of the pairs in contact one call each */\
    F_I(n_pairs)                                                                         \
    F_I(pz_n_sel) F_P(const int64_t *, pz_sel_rows) F_P(const int64_t *, pz_sel_cols)       \
    F_I(pz_n_rest) F_P(const int64_t *, pz_rest_rows) F_P(const double *, pz_rest_const)    \
    F_P(double *, pz_rest_acc)                                                           \
    F_I(pz_n_terms) F_P(const int64_t *, pz_term_slot) F_P(const int64_t *, pz_term_cols)  \
    F_P(const double *, pz_term_coef)                                                    \
    F_P(double *, Z) F_P(void *const *, dist_call) F_P(const double *, D)                   \
    F_P(const double *, contact) F_P(const double *, lengths) F_P(void *const *, pair_call) \
    F_P(double *, pz) F_P(double *, pp)                                                    \
    F_P(const double *, pU) F_P(const double *, pg) F_P(const double *, pH)                 \
    F_P(const int64_t *, pg_seg) F_P(const int64_t *, pg_to) F_P(const int64_t *, pg_from)  \
    F_P(const double *, pg_w)                                                            \
    F_P(const int64_t *, ph_seg) F_P(const int64_t *, ph_from) F_P(const int64_t *, ph_to)  \
    F_P(const double *, ph_w)                                                            \
    F_P(int64_t *, pair_active) F_I(n_pair_active)                                       \
    /* every entry of H a piece or pair can write (flat, row-major): the others stay \
     * zero, and only these are cleared, copied and scaled (a long arm's H is mostly \
     * zeros); n_hpat < 0: all n * n */                                              \
    F_I(n_hpat) F_P(const int64_t *, hpat)

/* Newton's settings, work space and result. */
#define MODARM_NEWTON_FIELDS(F_I, F_D, F_P, F_S)                                                \
    F_P(const double *, s) F_P(const double *, ss)      /* scale, outer(s, s) */           \
    F_D(stop) F_I(max_iter) F_D(step_limit)                                                  \
    F_I(chol_min)                                     /* Cholesky solve from this size */\
    F_P(void *, gesv) F_P(void *, posv) F_I(lapack64)     /* LAPACK (posv may be NULL) */    \
    F_P(double *, xt) F_P(double *, dz) F_P(double *, dx) F_P(double *, gs) F_P(double *, A)   \
    F_P(double *, ipiv)                                                                  \
    F_P(double *, x) F_P(double *, U) F_P(double *, g) F_P(double *, H)  /* in x; out all */  \
    F_I(code) F_I(iterations) F_D(gmax)                                                      \
    /* the stability test at a converged answer: Cholesky of H * ss_l2 - eps I */     \
    F_P(const double *, ss_l2) F_D(pd_tol) F_P(void *, potrf)                                \
    F_I(pd)                                           /* out: 1 yes, 0 no, -1 not tested */\
    F_I(n_dirs) F_P(const int64_t *, dirs)              /* unit-direction triples */      \
    /* the Hessian's envelope profiles (banded.py), tried in turn: each an order     \
     * (n), each row's first column (n) and the entries that must be zero (a segment \
     * of prof_zero); none holds: the dense factorisations */                        \
    F_I(n_prof) F_P(const int64_t *, prof_perm) F_P(const int64_t *, prof_first)           \
    F_P(const int64_t *, prof_zero_seg) F_P(const int64_t *, prof_zero)                     \
    F_P(double *, pv)                                 /* work: a permuted vector (n) */  \
    F_I(prof_used)                                    /* out: the last factorisation's */\
    /* where the envelope's Cholesky fails (H indefinite), LAPACK's band LU (dgbsv) on  \
     * the profile's band: each profile's half-width, the band's storage (work) */     \
    F_P(void *, gbsv) F_P(const int64_t *, prof_kd) F_P(double *, AB)

/* A simulator tick's first attempt: the states before, the tests, the outputs. */
#define MODARM_FOLLOW_FIELDS(F_I, F_D, F_P, F_S)                                                \
    F_I(np) F_I(hist)                                   /* parameters; states behind: 0..2 */\
    F_P(const double *, x0) F_P(const double *, x1) F_P(const double *, x2)                 \
    F_P(const double *, p0) F_P(const double *, p1) F_P(const double *, p2)                 \
    F_P(const double *, target) F_D(agreement) F_D(jump_tol)                                 \
    F_I(n_pos) F_P(const int64_t *, pos)                /* admissible: x[pos[k]] > 0 */    \
    F_P(double *, lin) F_P(double *, xg) F_P(double *, Hs)                                   \
    F_I(guess) F_D(jump) F_I(admissible)                  /* out */

/* The geometry at one configuration (vertices, their Jacobian transposed, lengths,
 * theirs, the gradient, the Hessian, the damping impulse). */
#define MODARM_DYN_PARTS_FIELDS(F_I, F_D, F_P, F_S)                                             \
    F_P(double *, V) F_P(double *, JT) F_P(double *, l) F_P(double *, JlT) F_P(double *, g)     \
    F_P(double *, H) F_P(double *, imp)

/* The dynamic step's settings, start, result and work space. */
#define MODARM_DYN_FIELDS(F_I, F_D, F_P, F_S)                                                   \
    F_I(n) F_I(nv) F_I(ne) F_D(h) F_D(tol) F_D(L) F_I(max_iter) F_I(damped)                           \
    F_P(const double *, s) F_P(const double *, c)                                          \
    F_I(ms_nnz) F_P(const int64_t *, ms_row) F_P(const int64_t *, ms_col)                   \
    F_P(const double *, ms_val)                       /* M_s, N·s²/mm */                 \
    F_P(void *const *, geo_call)                      /* x -> V, J, l, J_l */            \
    F_P(double *, geo_x) F_P(double *, geo_V) F_P(double *, geo_J) F_P(double *, geo_l)       \
    F_P(double *, geo_Jl)                                                                \
    F_P(void *, gemm) F_P(void *, gesv) F_I(lapack64)                                        \
    F_P(const double *, x0) F_P(const double *, mu0) F_P(const double *, V0)                \
    F_P(const double *, J0T) F_P(const double *, l0) F_P(const double *, Jl0T)              \
    F_P(double *, x1) F_P(double *, mu1)                /* in predictor; out the answer */ \
    F_S(dyn_parts_t, out)                                                                \
    F_P(double *, A0) F_P(double *, xm) F_P(double *, R) F_P(double *, Rt) F_P(double *, dx)   \
    F_P(double *, xt) F_P(double *, K0) F_P(double *, K) F_P(double *, ipiv) F_P(double *, S)  \
    F_P(double *, W) F_P(double *, dV) F_P(double *, cl)                                     \
    F_S(dyn_parts_t, pa) F_S(dyn_parts_t, pb)                                              \
    F_I(code) F_I(iterations) F_I(evaluations) F_D(err)

/* the lists by the C struct each defines (native.py reads this table too) */
#define MODARM_STRUCTS(X)                                                               \
    X(asm_t, MODARM_ASM_FIELDS)                                                        \
    X(newton_t, MODARM_NEWTON_FIELDS)                                                  \
    X(follow_t, MODARM_FOLLOW_FIELDS)                                                  \
    X(dyn_parts_t, MODARM_DYN_PARTS_FIELDS)                                            \
    X(dyn_t, MODARM_DYN_FIELDS)
