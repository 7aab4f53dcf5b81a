"""The EndoLIFT paper's reported values (shared/reference, "Results"), table by table, so
`endolift-twin paper` can put each twin number beside the paper's. Keys are the paper's
method names; None is the paper's N/A ("--"). Percentages as the paper prints them."""

ENDOLIFT, NO_VTL, MODEFLAG = "EndoLIFT", "no-VTL", "ModeFlag-LCRF"
DINO, QWEN_MLP, QWEN_GROOT = "DINOv2 + MLP", "Qwen3-VL + MLP", "Qwen3-VL + GR00T"
KEYWORD, TFIDF = "Keyword router + canonical policy", "TF-IDF router + canonical policy"
METHOD_ORDER = (DINO, QWEN_MLP, QWEN_GROOT, NO_VTL, KEYWORD, TFIDF, MODEFLAG, ENDOLIFT)

# Table "Directional performance on the held-out test set" (tab:offline_main)
OFFLINE_MAIN = {
    DINO: {"nav": (0.395, 0.328, 0.580), "wrong_advance": (0.064, 0.037, 0.557)},
    QWEN_MLP: {"nav": (0.392, 0.324, 0.576), "wrong_advance": (0.046, 0.033, 0.307)},
    QWEN_GROOT: {"nav": (0.351, 0.288, 0.535), "wrong_advance": (0.204, 0.181, 0.453)},
    NO_VTL: {"nav": (0.453, 0.412, 0.589), "wrong_advance": (0.059, 0.036, 0.067)},
    ENDOLIFT: {"nav": (0.565, 0.534, 0.668), "wrong_advance": (0.010, 0.005, 0.021)},
}

# Table "Test-set instruction-swap diagnostic" (tab:offline_language): shift in raw motor units
OFFLINE_LANGUAGE = {
    QWEN_MLP: {"shift": (1.615, 1.399, 2.683), "csf": 0.979, "flip": 0.376},
    QWEN_GROOT: {"shift": (1.587, 1.234, 4.645), "csf": 0.613, "flip": 0.248},
    NO_VTL: {"shift": (6.014, 5.762, 7.983), "csf": 0.856, "flip": 0.644},
    ENDOLIFT: {"shift": (3.484, 3.234, 5.503), "csf": 0.681, "flip": 0.452},
}

# Table "Instruction-following accuracy on the frozen 40-frame pool" (tab:m1_instruction_generalization)
IG_COLUMNS = ("seen", "english", "chinese", "oral", "noisy", "long", "all_unseen", "multi_flip")
INSTRUCTION_GENERALIZATION = {
    QWEN_MLP: (57.5, 60.0, 60.6, 57.5, 59.5, 61.3, 59.7, 20.0),
    QWEN_GROOT: (74.2, 62.9, 62.2, 66.6, 59.5, 65.8, 63.1, 30.0),
    NO_VTL: (90.8, 79.0, 79.1, 77.8, 75.5, 80.4, 78.2, 55.0),
    KEYWORD: (85.8, 50.0, 50.0, 50.0, 57.0, 61.7, 53.2, 5.0),
    TFIDF: (85.8, 50.0, 50.0, 67.5, 57.0, 50.0, 54.8, 7.5),
    MODEFLAG: (68.8, None, None, None, None, None, None, None),
    ENDOLIFT: (90.0, 84.2, 83.4, 85.3, 77.8, 84.6, 82.8, 55.0),
}
ROUTER_INTENT = {KEYWORD: 54.5, TFIDF: 56.8}           # router intent accuracy, %

# Table "ModeFlag reference versus canonical-text intervention" (tab:m1_modeflag)
MODEFLAG_TABLE = {MODEFLAG: {"ifa": 68.8, "flip": 37.5, "separation": 0.0166},
                  ENDOLIFT: {"ifa": 85.0, "flip": 70.0, "separation": 0.0476}}

# "Visual Observations Condition Bending": bending MAE (raw units), intact -> image shuffled
IMAGE_SHUFFLE = {"overall": (13.742, 14.148), "forward": (32.927, 34.227)}

# Tables "Closed-loop pilot" seen (tab:pilot_seen) and unseen (tab:pilot_unseen): successes of 10
CLOSED_LOOP_CELLS = (("colon", "navigation"), ("colon", "retraction"), ("lung", "navigation"),
                     ("stomach", "navigation"), ("lung", "retraction"), ("stomach", "retraction"))
CLOSED_LOOP = {
    DINO: (0, 0, 0, 0, 0, 0),
    QWEN_GROOT: (0, 0, 0, 0, 0, 0),
    QWEN_MLP: (4, 0, 8, 5, 0, 0),
    NO_VTL: (10, 4, 10, 10, 3, 5),
    ENDOLIFT: (10, 10, 10, 10, 10, 10),
}
FISHER = {"colon retraction": 0.0108, "colon overall": 0.0202, "unseen retraction": 4.51e-5,
          "unseen overall": 1.85e-4}     # EndoLIFT vs no-VTL, two-sided

# Table "Quantitative ex-vivo porcine-trachea validation" (tab:exvivo)
EXVIVO = {"Trial success": "10/10; exact 95% CI [69.2, 100]%",
          "Total duration / control steps": "162.9 s / 3,257 steps",
          "Human trigger -> instruction switch": "445 +- 126 ms (350-700)",
          "Instruction switch -> first Retract": "54 +- 61 ms (23-224); about 1 step at 20 Hz",
          "Retract among post-trigger axial-dominant steps": "1,127/1,127 = 100%",
          "Post-trigger bending activity": "5.2% (36.4% pre-trigger)",
          "Human takeover": "0; human_takeover=0 throughout"}
