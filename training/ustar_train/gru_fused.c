/* The GRU recurrence of training (gru_fused.py): forward storing what the backward needs,
 * and the backward through time, for float32 batches on one CPU thread.
 *
 * PyTorch's GRU (gate order r, z, n): with gi = W_ih x_t + b_ih given for every step,
 *   gh = W_hh h + b_hh;  r = s(gi_r + gh_r);  z = s(gi_z + gh_z);
 *   n = tanh(gi_n + r * gh_n);  h' = (1 - z) n + z h,   h_0 = 0.
 * Layouts (row-major): gi [B, T, 3H]; whh [3H, H]; whh_t [H, 3H] (whh transposed);
 * hs [T + 1, B, H] (hs[0] = 0); gates [T, B, 4H] (r, z, n, gh_n). The backward writes
 * dgi [B, T, 3H] and dgh [T, B, 3H] (the gradient of gh, for dW_hh and db_hh, summed
 * by the caller in one product).
 * exp is a degree-6 polynomial on a range-reduced argument (relative error below 2e-7
 * on [-87, 87], gru_fused.py's test); the loops are plain arithmetic so that the
 * compiler vectorises them (blocks of 64 outputs kept in registers). H must be a multiple of 64.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

static inline float exp_poly(float x) {
    x = x < -87.0f ? -87.0f : (x > 87.0f ? 87.0f : x);
    const float t = x * 1.44269504088896341f;
    const float magic = 12582912.0f; /* 1.5 * 2^23: adding and subtracting rounds to an integer */
    const float n = (t + magic) - magic;
    const float r = (x - n * 0.693145751953125f) - n * 1.428606765330187045e-06f;
    float p = 1.0f / 720.0f;
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    union { int32_t i; float f; } s;
    s.i = ((int32_t)n + 127) << 23;
    return p * s.f;
}

static inline float sigm(float x) { return 1.0f / (1.0f + exp_poly(-x)); }

static inline float tanh_(float x) {
    /* tanh x = sign(x) (1 - e) / (1 + e), e = exp(-2|x|): relative error stays small near 0 */
    const float a = x < 0.0f ? -x : x;
    const float e = exp_poly(-2.0f * a);
    const float v = (1.0f - e) / (1.0f + e);
    return x < 0.0f ? -v : v;
}

#define BLK 64

#ifndef ROWS
#define ROWS 4
#endif

/* out[b, j] = init[b, j] + sum_k in[b, k] w[k, j] for j < J, k < K (w [K, J] row-major,
 * J a multiple of BLK); init is bias[j] when bias is given, else out[b, j] itself. ROWS
 * batch rows share each load of w. */
static void matmul_acc(int B, int K, int J, const float *restrict in, const float *restrict w,
                       const float *restrict bias, float *restrict out) {
    int b = 0;
    for (; b + ROWS <= B; b += ROWS) {
        const float *x = in + (size_t)b * K;
        float *o = out + (size_t)b * J;
        for (int jb = 0; jb < J; jb += BLK) {
            float acc[ROWS][BLK];
            for (int i = 0; i < ROWS; i++)
                for (int j = 0; j < BLK; j++) acc[i][j] = bias ? bias[jb + j] : o[(size_t)i * J + jb + j];
            for (int k = 0; k < K; k++) {
                const float *wk = w + (size_t)k * J + jb;
                for (int i = 0; i < ROWS; i++) {
                    const float xk = x[(size_t)i * K + k];
                    for (int j = 0; j < BLK; j++) acc[i][j] += xk * wk[j];
                }
            }
            for (int i = 0; i < ROWS; i++)
                for (int j = 0; j < BLK; j++) o[(size_t)i * J + jb + j] = acc[i][j];
        }
    }
    for (; b < B; b++) {
        const float *x = in + (size_t)b * K;
        float *o = out + (size_t)b * J;
        for (int jb = 0; jb < J; jb += BLK) {
            float acc[BLK];
            for (int j = 0; j < BLK; j++) acc[j] = bias ? bias[jb + j] : o[jb + j];
            for (int k = 0; k < K; k++) {
                const float xk = x[k];
                const float *wk = w + (size_t)k * J + jb;
                for (int j = 0; j < BLK; j++) acc[j] += xk * wk[j];
            }
            for (int j = 0; j < BLK; j++) o[jb + j] = acc[j];
        }
    }
}

/* One step's gates of one batch row: r, z, n, h' and what the backward keeps. */
static void gate_step(int H, const float *restrict xr, const float *restrict xz, const float *restrict xn,
                      const float *restrict gr, const float *restrict gz, const float *restrict gn,
                      const float *restrict h, float *restrict hn, float *restrict sr, float *restrict sz,
                      float *restrict sn, float *restrict sg) {
    for (int j = 0; j < H; j++) {
        const float r = sigm(xr[j] + gr[j]);
        const float z = sigm(xz[j] + gz[j]);
        const float n = tanh_(xn[j] + r * gn[j]);
        hn[j] = (1.0f - z) * n + z * h[j];
        sr[j] = r;
        sz[j] = z;
        sn[j] = n;
        sg[j] = gn[j];
    }
}

/* The gate part of one step's backward for one batch row; dh becomes dh' z (the W_hh part is
 * added after). */
static void gate_back(int H, const float *restrict r_, const float *restrict z_, const float *restrict n_,
                      const float *restrict ghn, const float *restrict h, float *restrict dh,
                      float *restrict dxr, float *restrict dxz, float *restrict dxn, float *restrict dgr,
                      float *restrict dgz, float *restrict dgn) {
    for (int j = 0; j < H; j++) {
        const float r = r_[j], z = z_[j], n = n_[j];
        const float d = dh[j];
        const float dnp = d * (1.0f - z) * (1.0f - n * n);
        const float dzp = d * (h[j] - n) * z * (1.0f - z);
        const float drp = dnp * ghn[j] * r * (1.0f - r);
        dxr[j] = drp;
        dxz[j] = dzp;
        dxn[j] = dnp;
        dgr[j] = drp;
        dgz[j] = dzp;
        dgn[j] = dnp * r;
        dh[j] = d * z;
    }
}

int ustar_gru_forward(int B, int T, int H, const float *gi, const float *whh_t, const float *bhh,
                      float *hs, float *gates, float *gh_scratch) {
    if (H % BLK != 0) return 1;
    const int G = 3 * H;
    memset(hs, 0, sizeof(float) * (size_t)B * H);
    for (int t = 0; t < T; t++) {
        const float *h = hs + (size_t)t * B * H;
        float *hn = hs + (size_t)(t + 1) * B * H;
        float *gt = gates + (size_t)t * B * 4 * H;
        matmul_acc(B, H, G, h, whh_t, bhh, gh_scratch);
        for (int b = 0; b < B; b++) {
            const float *x = gi + ((size_t)b * T + t) * G;
            const float *g = gh_scratch + (size_t)b * G;
            float *gb = gt + (size_t)b * 4 * H;
            gate_step(H, x, x + H, x + 2 * H, g, g + H, g + 2 * H, h + (size_t)b * H, hn + (size_t)b * H,
                      gb, gb + H, gb + 2 * H, gb + 3 * H);
        }
    }
    return 0;
}

int ustar_gru_backward(int B, int T, int H, const float *whh, const float *hs, const float *gates,
                       const float *dh_last, float *dgi, float *dgh, float *dh_scratch) {
    if (H % BLK != 0) return 1;
    const int G = 3 * H;
    float *dh = dh_scratch; /* [B, H], the gradient of h_{t+1} */
    memcpy(dh, dh_last, sizeof(float) * (size_t)B * H);
    for (int t = T - 1; t >= 0; t--) {
        const float *h = hs + (size_t)t * B * H;
        const float *gt = gates + (size_t)t * B * 4 * H;
        float *dg = dgh + (size_t)t * B * G;
        for (int b = 0; b < B; b++) {
            const float *gb = gt + (size_t)b * 4 * H;
            float *dgb = dg + (size_t)b * G;
            float *dx = dgi + ((size_t)b * T + t) * G;
            gate_back(H, gb, gb + H, gb + 2 * H, gb + 3 * H, h + (size_t)b * H, dh + (size_t)b * H,
                      dx, dx + H, dx + 2 * H, dgb, dgb + H, dgb + 2 * H);
        }
        /* dh_t = dh' z + dgh W_hh: whh [3H, H] is already the [K = 3H, J = H] layout */
        matmul_acc(B, G, H, dg, whh, NULL, dh);
    }
    return 0;
}
