/* The overhead benchmark's C baseline: tools/bench/bare.py's loop on libmodbus's client, nothing else.
 *
 *   bare_loop WARMUP DEVICE...
 *   DEVICE = -d HOST PORT UNIT PERIOD_NS TIMEOUT_US POLLS (TABLE ADDRESS COUNT)...
 *
 * TABLE is coil (FC1 modbus_read_bits), discrete (FC2 modbus_read_input_bits), holding (FC3
 * modbus_read_registers) or input (FC4 modbus_read_input_registers); the triples are the device's read plan
 * (gatewayd.codecs.modbus.plan_reads), in the order gatewayd sends them. One TCP connection per device, one
 * thread for all: each device has its own fixed-period grid on CLOCK_MONOTONIC (absolute deadlines slept to
 * with clock_nanosleep TIMER_ABSTIME; a late poll skips the slots it missed, so the grid never drifts), and
 * every wake-up does the requests of each device that is due, one device after another. WARMUP unmeasured
 * polls per device first, then a fresh grid and POLLS measured polls of each device; the process CPU clock
 * (CLOCK_PROCESS_CPUTIME_ID, user + system) over the measured part only. Prints one JSON line,
 * {"cpu_ns", "polls", "wall_s"}, as bare.py does. A failed or short read is an error exit with a message.
 */
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <modbus.h>

enum table { COIL, DISCRETE, HOLDING, INPUT };
static const char *const TABLES[] = {"coil", "discrete", "holding", "input"};

struct read {
    enum table table;
    int address, count;
};

struct device {
    const char *host;
    int port, unit;
    long long period;      /* ns */
    long timeout_us;
    long polls;            /* measured polls */
    int nreads;
    struct read *reads;
    modbus_t *ctx;
    long long due;         /* next deadline, CLOCK_MONOTONIC ns */
    long left;             /* polls left in the current phase */
};

static uint8_t bits[MODBUS_MAX_READ_BITS];
static uint16_t registers[MODBUS_MAX_READ_REGISTERS];

static long long ns(clockid_t clock) {
    struct timespec t;
    clock_gettime(clock, &t);
    return t.tv_sec * 1000000000LL + t.tv_nsec;
}

static void die(const char *what, const char *detail) {
    fprintf(stderr, "bare_loop: %s: %s\n", what, detail);
    exit(1);
}

static long number(const char *text, long low, long high, const char *what) {
    char *end;
    errno = 0;
    long value = strtol(text, &end, 10);
    if (errno != 0 || *end != '\0' || end == text || value < low || value > high) die(what, text);
    return value;
}

static enum table table_of(const char *name) {
    for (int i = 0; i < 4; i++)
        if (strcmp(name, TABLES[i]) == 0) return (enum table)i;
    die("unknown table (coil, discrete, holding, input)", name);
    return COIL;
}

/* Parses the devices from argv[2..]; returns how many. */
static int parse(int argc, char **argv, struct device *devices) {
    int n = 0;
    for (int i = 2; i < argc;) {
        if (strcmp(argv[i], "-d") != 0 || i + 7 > argc)
            die("expected -d HOST PORT UNIT PERIOD_NS TIMEOUT_US POLLS", argv[i]);
        struct device *d = &devices[n++];
        d->host = argv[i + 1];
        d->port = (int)number(argv[i + 2], 1, 65535, "port");
        d->unit = (int)number(argv[i + 3], 0, 255, "unit id");
        d->period = number(argv[i + 4], 1, 3600000000000L, "period (ns)");
        d->timeout_us = number(argv[i + 5], 1, 60000000L, "timeout (µs)");
        d->polls = number(argv[i + 6], 0, 1000000000L, "polls");
        i += 7;
        d->reads = calloc((size_t)(argc - i) / 3 + 1, sizeof *d->reads);
        if (d->reads == NULL) die("calloc", strerror(errno));
        d->nreads = 0;
        while (i < argc && strcmp(argv[i], "-d") != 0) {
            if (i + 3 > argc) die("a read is TABLE ADDRESS COUNT", argv[i]);
            struct read *r = &d->reads[d->nreads++];
            r->table = table_of(argv[i]);
            r->address = (int)number(argv[i + 1], 0, 65535, "address");
            int limit = r->table <= DISCRETE ? MODBUS_MAX_READ_BITS : MODBUS_MAX_READ_REGISTERS;
            r->count = (int)number(argv[i + 2], 1, limit, "count");
            i += 3;
        }
        if (d->nreads == 0) die("a device without reads", d->host);
    }
    return n;
}

static void connect_device(struct device *d) {
    d->ctx = modbus_new_tcp(d->host, d->port);
    if (d->ctx == NULL) die("modbus_new_tcp", modbus_strerror(errno));
    /* As gatewayd's driver: the bus timeout per response, no retries, no error recovery (libmodbus's default). */
    if (modbus_set_slave(d->ctx, d->unit) < 0
        || modbus_set_response_timeout(d->ctx, (uint32_t)(d->timeout_us / 1000000),
                                       (uint32_t)(d->timeout_us % 1000000)) < 0
        || modbus_connect(d->ctx) < 0) {
        fprintf(stderr, "bare_loop: cannot connect to %s:%d: %s\n", d->host, d->port, modbus_strerror(errno));
        exit(1);
    }
}

/* One poll: every read of the plan, one request after another. */
static void poll_device(const struct device *d) {
    for (int i = 0; i < d->nreads; i++) {
        const struct read *r = &d->reads[i];
        int rc;
        switch (r->table) {
        case COIL: rc = modbus_read_bits(d->ctx, r->address, r->count, bits); break;
        case DISCRETE: rc = modbus_read_input_bits(d->ctx, r->address, r->count, bits); break;
        case HOLDING: rc = modbus_read_registers(d->ctx, r->address, r->count, registers); break;
        default: rc = modbus_read_input_registers(d->ctx, r->address, r->count, registers); break;
        }
        if (rc != r->count) {
            fprintf(stderr, "bare_loop: %s:%d read of %s %d x %d: %s\n", d->host, d->port, TABLES[r->table],
                    r->address, r->count, rc < 0 ? modbus_strerror(errno) : "short reply");
            exit(1);
        }
    }
}

static void sleep_until(long long deadline) {
    struct timespec t = {.tv_sec = deadline / 1000000000LL, .tv_nsec = deadline % 1000000000LL};
    int rc;
    while ((rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL)) == EINTR) {}
    if (rc != 0) die("clock_nanosleep", strerror(rc));
}

/* One phase: `polls` polls of every device (the warm-up count if polls >= 0, else each device's own). */
static void phase(struct device *devices, int n, long polls) {
    long long start = ns(CLOCK_MONOTONIC);
    int active = 0;
    for (int i = 0; i < n; i++) {
        devices[i].due = start;
        devices[i].left = polls >= 0 ? polls : devices[i].polls;
        active += devices[i].left > 0;
    }
    while (active > 0) {
        long long next = -1;
        for (int i = 0; i < n; i++)
            if (devices[i].left > 0 && (next < 0 || devices[i].due < next)) next = devices[i].due;
        if (next > ns(CLOCK_MONOTONIC)) sleep_until(next);
        long long now = ns(CLOCK_MONOTONIC);
        for (int i = 0; i < n; i++) {
            struct device *d = &devices[i];
            if (d->left <= 0 || d->due > now) continue;
            poll_device(d);
            active -= --d->left == 0;
            d->due += d->period;
            long long after = ns(CLOCK_MONOTONIC);
            if (d->due <= after) d->due += ((after - d->due) / d->period + 1) * d->period;  /* skip missed slots */
        }
    }
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s WARMUP -d HOST PORT UNIT PERIOD_NS TIMEOUT_US POLLS (TABLE ADDRESS COUNT)... "
                        "[-d ...]\n", argv[0]);
        return 64;
    }
    long warmup = number(argv[1], 0, 1000000000L, "warm-up polls");
    struct device *devices = calloc((size_t)argc / 7 + 1, sizeof *devices);
    if (devices == NULL) die("calloc", strerror(errno));
    int n = parse(argc, argv, devices);
    if (n == 0) die("no devices", "give at least one -d");
    for (int i = 0; i < n; i++) connect_device(&devices[i]);
    phase(devices, n, warmup);
    long long cpu = ns(CLOCK_PROCESS_CPUTIME_ID), wall = ns(CLOCK_MONOTONIC);
    phase(devices, n, -1);
    cpu = ns(CLOCK_PROCESS_CPUTIME_ID) - cpu;
    wall = ns(CLOCK_MONOTONIC) - wall;
    long polls = 0;
    for (int i = 0; i < n; i++) {
        polls += devices[i].polls;
        modbus_close(devices[i].ctx);
        modbus_free(devices[i].ctx);
        free(devices[i].reads);
    }
    free(devices);
    printf("{\"cpu_ns\": %lld, \"polls\": %ld, \"wall_s\": %.6f}\n", cpu, polls, (double)wall / 1e9);
    return 0;
}
