/*
 * insnmix: a TCG plugin for qemu-aarch64 (user mode, plugin API version 1 as in qemu 7.2) that counts the
 * instructions the guest executes, per emulated thread (vCPU), split into classes decoded from each
 * instruction's A64 encoding:
 *
 *   fp32_simd     Advanced SIMD floating-point arithmetic on single-precision lanes (FMLA .4s, FADD .4s, ...)
 *   fp16_simd     Advanced SIMD half-precision arithmetic (ARMv8.2 FP16: FMLA .8h, ...; FMLAL)
 *   fp16_convert  FCVTL/FCVTN between half and single precision (fp16 storage without fp16 arithmetic)
 *   int8_dot      SDOT/UDOT/USDOT/SUDOT (ARMv8.2 dot product)
 *   int8_mmla     SMMLA/UMMLA/USMMLA (ARMv8.6 i8mm)
 *   bf16          BFDOT/BFMMLA/BFMLAL/BFCVT
 *   simd_other    every other Advanced SIMD data-processing instruction (integer, permutes, moves, fp64)
 *   fp_scalar     scalar floating point (FMADD s/d/h, FCVT, FMOV, ...)
 *   simd_ldst     loads and stores of SIMD&FP registers
 *   ldst          other loads and stores
 *   sve           SVE encodings
 *   other         integer data processing, branches, system
 *
 * Markers: when the guest makes the (otherwise unused) system call number MARK (option mark=N, default
 * 50805) with a label in its first argument, the plugin writes the running totals of every class, summed
 * over all threads, and each thread's total to the output file (option out=PATH). The guest brackets each
 * network call with markers, so a call's count is the difference of two consecutive lines: start-up,
 * imports and loading never enter it. The system call itself fails with ENOSYS.
 *
 * Counting is per translated block: each block's class histogram is made once, at translation, and added
 * to the executing thread's counters by one callback per executed block.
 *
 * Option dump=PATH writes each distinct instruction word once, with its class and qemu's disassembly,
 * to check the decoder against the disassembler (scripts/arm/speed/check_dump.py).
 */
#include <glib.h>
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <qemu-plugin.h>

QEMU_PLUGIN_EXPORT int qemu_plugin_version = QEMU_PLUGIN_VERSION;

enum {
    C_FP32, C_FP16, C_FP16CVT, C_DOT, C_MMLA, C_BF16, C_SIMD_OTHER, C_FP_SCALAR, C_SIMD_LDST, C_LDST, C_SVE,
    C_OTHER, N_CLASSES
};
static const char *const class_names[N_CLASSES] = {
    "fp32_simd", "fp16_simd", "fp16_convert", "int8_dot", "int8_mmla", "bf16", "simd_other", "fp_scalar",
    "simd_ldst", "ldst", "sve", "other",
};

#define MAX_VCPUS 512
static uint64_t counts[MAX_VCPUS][N_CLASSES];
static uint64_t mark_nr = 50805;
static FILE *out;
static FILE *dump;
static GHashTable *seen;
static GMutex dump_lock;

typedef struct {
    uint32_t n_used;
    uint8_t cls[N_CLASSES];
    uint32_t n[N_CLASSES];
} BlockMix;

#define BIT(x, b) (((x) >> (b)) & 1u)
#define FIELD(x, lo, width) (((x) >> (lo)) & ((1u << (width)) - 1u))

/* floating-point width of a "sz" bit: 0 single, 1 double (double is counted with simd_other) */
static int fp_by_sz(uint32_t sz)
{
    return sz ? C_SIMD_OTHER : C_FP32;
}

/* element size field of the indexed-element forms: 00 half, 10 single, 11 double */
static int fp_by_size(uint32_t size)
{
    switch (size) {
    case 0: return C_FP16;
    case 2: return C_FP32;
    default: return C_SIMD_OTHER;
    }
}

/* AdvSIMD three same, three same fp16, three-register extension, two-register misc, across lanes
 * (bits 28:24 = 01110 vector, 11110 scalar) */
static int classify_simd_reg(uint32_t x)
{
    uint32_t u = BIT(x, 29), size = FIELD(x, 22, 2);
    if (BIT(x, 21) && BIT(x, 10)) { /* three same */
        uint32_t op = FIELD(x, 11, 5);
        if (op == 0x1d && !u && !BIT(x, 22)) {
            return C_FP16; /* FMLAL, FMLSL: fp16 products, fp32 accumulation */
        }
        if (op == 0x19 && u && !BIT(x, 22)) {
            return C_FP16; /* FMLAL2, FMLSL2 */
        }
        if (op >= 0x18) {
            return fp_by_sz(BIT(x, 22));
        }
        return C_SIMD_OTHER;
    }
    if (!BIT(x, 21) && BIT(x, 22) && FIELD(x, 14, 2) == 0 && BIT(x, 10)) {
        return C_FP16; /* three same fp16 */
    }
    if (!BIT(x, 21) && BIT(x, 15) && BIT(x, 10)) { /* three-register extension */
        uint32_t op = FIELD(x, 11, 4);
        switch (op) {
        case 0x2: /* SDOT, UDOT */
        case 0x3: /* USDOT */
            return C_DOT;
        case 0x4: /* SMMLA, UMMLA */
        case 0x5: /* USMMLA */
            return C_MMLA;
        case 0xd: /* BFMMLA (U=1) */
            return u ? C_BF16 : C_SIMD_OTHER;
        case 0xf: /* BFDOT, BFMLAL (U=0) */
            return u ? C_SIMD_OTHER : C_BF16;
        default:
            if (op >= 0x8 && op <= 0xe) { /* FCMLA, FCADD */
                return size == 1 ? C_FP16 : size == 2 ? C_FP32 : C_SIMD_OTHER;
            }
            return C_SIMD_OTHER; /* SQRDMLAH, SQRDMLSH */
        }
    }
    if (!BIT(x, 21) && BIT(x, 10)) {
        return C_SIMD_OTHER; /* copy (DUP, INS, UMOV) */
    }
    if (FIELD(x, 17, 5) == 0x10 && FIELD(x, 10, 2) == 2) { /* two-register misc */
        uint32_t op = FIELD(x, 12, 5);
        if (op == 0x16 && !u) { /* FCVTN from single to half, from double to single; BFCVTN */
            return size == 0 ? C_FP16CVT : size == 2 ? C_BF16 : C_SIMD_OTHER;
        }
        if (op == 0x17 && !u && !BIT(x, 23)) { /* FCVTL from half to single, from single to double */
            return size == 0 ? C_FP16CVT : C_SIMD_OTHER;
        }
        if (op == 0x1c && BIT(x, 23)) {
            return C_SIMD_OTHER; /* URECPE, URSQRTE */
        }
        if ((op >= 0x0c && op <= 0x0f && BIT(x, 23)) || op >= 0x18) {
            return fp_by_sz(BIT(x, 22));
        }
        return C_SIMD_OTHER;
    }
    if (FIELD(x, 17, 5) == 0x1c && FIELD(x, 10, 2) == 2) {
        return C_FP16; /* two-register misc fp16 */
    }
    if (FIELD(x, 17, 5) == 0x18 && FIELD(x, 10, 2) == 2) { /* across lanes */
        uint32_t op = FIELD(x, 12, 5);
        if (op == 0x0c || op == 0x0f) {
            return u ? C_FP32 : C_FP16; /* FMAXNMV, FMAXV, ...: the fp16 forms have U=0 */
        }
        return C_SIMD_OTHER;
    }
    return C_SIMD_OTHER; /* three different, permute, extract, table */
}

/* AdvSIMD indexed element (bits 28:24 = 01111 vector, 11111 scalar, bit 10 = 0) */
static int classify_simd_elem(uint32_t x)
{
    uint32_t u = BIT(x, 29), size = FIELD(x, 22, 2), op = FIELD(x, 12, 4);
    switch (op) {
    case 0x1: /* FMLA; FCMLA when U=1 */
    case 0x5: /* FMLS; FCMLA when U=1 */
        if (u) {
            return size == 1 ? C_FP16 : size == 2 ? C_FP32 : C_SIMD_OTHER;
        }
        return fp_by_size(size);
    case 0x3:
    case 0x7:
        if (u) { /* FCMLA */
            return size == 1 ? C_FP16 : size == 2 ? C_FP32 : C_SIMD_OTHER;
        }
        return C_SIMD_OTHER; /* SQDMLAL, SQDMLSL */
    case 0x9: /* FMUL, FMULX */
        return fp_by_size(size);
    case 0x0: /* FMLAL when U=0; MLA when U=1 */
    case 0x4: /* FMLSL when U=0; MLS when U=1 */
        return u ? C_SIMD_OTHER : (size == 2 ? C_FP16 : C_SIMD_OTHER);
    case 0x8: /* FMLAL2 when U=1; MUL when U=0 */
    case 0xc: /* FMLSL2 when U=1; SQDMULH when U=0 */
        return u && size == 2 ? C_FP16 : C_SIMD_OTHER;
    case 0xe: /* SDOT, UDOT */
        return size == 2 ? C_DOT : C_SIMD_OTHER;
    case 0xf: /* U=0: SUDOT (00), BFDOT (01), USDOT (10), BFMLAL (11); U=1: SQRDMLSH */
        if (u) {
            return C_SIMD_OTHER;
        }
        return (size == 0 || size == 2) ? C_DOT : C_BF16;
    default:
        return C_SIMD_OTHER; /* SMLAL, SMULL, SQDMULH, SQRDMULH, SQRDMLAH, ... */
    }
}

static int classify(uint32_t x)
{
    if ((x & 0x1e000000u) == 0x04000000u) {
        return C_SVE; /* op1 = 0010 */
    }
    if ((x & 0x0a000000u) == 0x08000000u) { /* op1 = x1x0: loads and stores, bit 26 = V */
        return BIT(x, 26) ? C_SIMD_LDST : C_LDST;
    }
    if ((x & 0x0e000000u) != 0x0e000000u) {
        return C_OTHER; /* data processing (immediate, register), branches, system */
    }
    /* op1 = x111: scalar floating point and Advanced SIMD */
    if (!BIT(x, 30) && BIT(x, 28)) {
        return C_FP_SCALAR; /* bits 28:25 = 1111 with bit 30 = 0: FP data processing, FP <-> integer */
    }
    if (BIT(x, 31)) {
        return C_SIMD_OTHER;
    }
    switch (FIELD(x, 24, 5)) {
    case 0x0e: /* vector */
    case 0x1e: /* scalar (bit 30 = 1) */
        if (FIELD(x, 24, 5) == 0x0e || BIT(x, 30)) {
            return classify_simd_reg(x);
        }
        return C_SIMD_OTHER;
    case 0x0f:
    case 0x1f:
        if (BIT(x, 10)) {
            /* modified immediate, shift by immediate (including the fixed-point conversions) */
            return C_SIMD_OTHER;
        }
        return classify_simd_elem(x);
    default:
        return C_SIMD_OTHER; /* crypto, ... */
    }
}

static void block_exec(unsigned int vcpu, void *udata)
{
    const BlockMix *m = udata;
    uint64_t *c = counts[vcpu % MAX_VCPUS];
    for (uint32_t i = 0; i < m->n_used; i++) {
        c[m->cls[i]] += m->n[i];
    }
}

static void block_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb)
{
    uint32_t hist[N_CLASSES] = { 0 };
    size_t n = qemu_plugin_tb_n_insns(tb);
    for (size_t i = 0; i < n; i++) {
        struct qemu_plugin_insn *insn = qemu_plugin_tb_get_insn(tb, i);
        uint32_t word = 0;
        size_t size = qemu_plugin_insn_size(insn);
        memcpy(&word, qemu_plugin_insn_data(insn), size < 4 ? size : 4);
        int cls = classify(word);
        hist[cls]++;
        if (dump) {
            g_mutex_lock(&dump_lock);
            if (!g_hash_table_contains(seen, GUINT_TO_POINTER(word))) {
                g_hash_table_add(seen, GUINT_TO_POINTER(word));
                char *text = qemu_plugin_insn_disas(insn);
                fprintf(dump, "%08" PRIx32 "\t%s\t%s\n", word, class_names[cls], text ? text : "?");
                g_free(text);
            }
            g_mutex_unlock(&dump_lock);
        }
    }
    BlockMix *m = g_new0(BlockMix, 1);
    for (int k = 0; k < N_CLASSES; k++) {
        if (hist[k]) {
            m->cls[m->n_used] = (uint8_t)k;
            m->n[m->n_used] = hist[k];
            m->n_used++;
        }
    }
    qemu_plugin_register_vcpu_tb_exec_cb(tb, block_exec, QEMU_PLUGIN_CB_NO_REGS, m);
}

static void write_totals(const char *what, uint64_t label, unsigned int vcpu)
{
    uint64_t total[N_CLASSES] = { 0 };
    GString *threads = g_string_new(NULL);
    for (int v = 0; v < MAX_VCPUS; v++) {
        uint64_t sum = 0;
        for (int k = 0; k < N_CLASSES; k++) {
            total[k] += counts[v][k];
            sum += counts[v][k];
        }
        if (sum) {
            g_string_append_printf(threads, " t%d=%" PRIu64, v, sum);
        }
    }
    fprintf(out, "%s %" PRIu64 " vcpu=%u", what, label, vcpu);
    for (int k = 0; k < N_CLASSES; k++) {
        fprintf(out, " %s=%" PRIu64, class_names[k], total[k]);
    }
    fprintf(out, "%s\n", threads->str);
    fflush(out);
    g_string_free(threads, TRUE);
}

static void on_syscall(qemu_plugin_id_t id, unsigned int vcpu, int64_t num, uint64_t a1, uint64_t a2,
                       uint64_t a3, uint64_t a4, uint64_t a5, uint64_t a6, uint64_t a7, uint64_t a8)
{
    if ((uint64_t)num == mark_nr) {
        write_totals("mark", a1, vcpu);
    }
}

static void plugin_exit(qemu_plugin_id_t id, void *p)
{
    write_totals("exit", 0, 0);
    if (dump) {
        fflush(dump);
    }
}

QEMU_PLUGIN_EXPORT int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc, char **argv)
{
    const char *out_path = NULL, *dump_path = NULL;
    if (strcmp(info->target_name, "aarch64") != 0) {
        fprintf(stderr, "insnmix: decodes A64 only, not %s\n", info->target_name);
        return -1;
    }
    for (int i = 0; i < argc; i++) {
        if (g_str_has_prefix(argv[i], "out=")) {
            out_path = argv[i] + 4;
        } else if (g_str_has_prefix(argv[i], "dump=")) {
            dump_path = argv[i] + 5;
        } else if (g_str_has_prefix(argv[i], "mark=")) {
            mark_nr = g_ascii_strtoull(argv[i] + 5, NULL, 0);
        } else {
            fprintf(stderr, "insnmix: unknown option %s (out=PATH, dump=PATH, mark=N)\n", argv[i]);
            return -1;
        }
    }
    if (!out_path) {
        fprintf(stderr, "insnmix: out=PATH is required\n");
        return -1;
    }
    out = fopen(out_path, "w");
    if (!out) {
        fprintf(stderr, "insnmix: cannot write %s\n", out_path);
        return -1;
    }
    if (dump_path) {
        dump = fopen(dump_path, "w");
        if (!dump) {
            fprintf(stderr, "insnmix: cannot write %s\n", dump_path);
            return -1;
        }
        seen = g_hash_table_new(g_direct_hash, g_direct_equal);
    }
    fprintf(out, "classes");
    for (int k = 0; k < N_CLASSES; k++) {
        fprintf(out, " %s", class_names[k]);
    }
    fprintf(out, "\n");
    fflush(out);
    qemu_plugin_register_vcpu_tb_trans_cb(id, block_trans);
    qemu_plugin_register_vcpu_syscall_cb(id, on_syscall);
    qemu_plugin_register_atexit_cb(id, plugin_exit, NULL);
    return 0;
}
