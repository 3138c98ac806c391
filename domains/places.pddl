; dashkb place-level domain: the global planner over the topological and semantic layers.
;
; One domain holds the four groups of actions (navigation, epistemic exploration, semantic goals,
; assumptive exploration and human interaction) so that one problem can combine them: finding a
; kitchen may need moves, the exploration of a placeholder and a bet on what lies there. PDDL
; has no include, so splitting the groups into files would either duplicate schemas or give
; files that are not domains on their own.
;
; Objects: every place and placeholder of the topological layer is a `node` (named n<id>);
; categories are `category` objects (the DGSM's class keys, and the categories a person may
; name); the semantic layer's rooms are `room` objects (r<id>).
;
; Costs (dashkb.planning.costs; SCALE = 100 cost units per nat, METRE_COST = 25 per metre):
;   (path-cost ?a ?b)     = max(1, round(SCALE * -ln p + METRE_COST * length)) for a path of
;                           navigability p and length [m];
;   (category-cost ?n ?c) = max(1, round(SCALE * -ln P(c | place n)))  (semantic layer);
;   (room-cost ?r ?c)     = max(1, round(SCALE * -ln P(c | room r)));
;   (assume-cost ?n ?c)   = max(1, round(SCALE * -ln P_at(c | placeholder n))), the bet that the
;                           space at n is of c: the DGSM's expectation from the partial
;                           peripersonal grid; with a room prior (the loop's policy "bets",
;                           which also states beyond-cost) times the gate of the room n extends (a room
;                           recognised as another category makes it expensive); for a category
;                           the DGSM does not know, P(a room | n) * P(novel) * prior(c | novel), + ASK_COST
;                           (only a person's answer settles it) (dashkb.planning.bets);
;   (beyond-cost ?n ?c)   = max(1, round(SCALE * -ln (P(doorway | n) * P(c | a room)))), the bet
;                           that n is a doorway and the room behind it is of c (+ ASK_COST for
;                           a category the DGSM does not know, as above);
;   (answer-cost ?n ?c)   = ASK_COST + max(1, round(SCALE * -ln P(a person asked at n answers c))):
;                           P(c | a novel place) of the answers; with a room prior (policy "bets"),
;                           for a category the DGSM does not know, the DGSM's evidence at n: the
;                           room mass of n's own distribution times P(c | a room) (dashkb.planning.bets).
; Every action that increases the cost does so once (unified-planning's reader keeps a single
; cost per action), and the domain is STRIPS with action costs only (no negative
; preconditions), so every planner unified-planning offers can read it.
(define (domain dash-places)
  (:requirements :strips :typing :action-costs)
  (:types node category room)
  (:predicates
    (at ?n - node)                              ; the robot is at node n
    (path ?a - node ?b - node)                  ; a path (navigation affordance), both directions
    (explored ?n - node)                        ; a place, or a placeholder explored in the plan
    (placeholder ?n - node)                     ; unexplored space
    (of-category ?n - node ?c - category)       ; place n may be of category c
    (in-room ?n - node ?r - room)
    (room-category ?r - room ?c - category)     ; room r may be of category c
    (expected-category ?n - node ?c - category) ; placeholder n is expected to be of category c
    (expected-beyond ?n - node ?c - category)   ; placeholder n may be a door to a room of category c
    (novel ?n - node)                           ; place n is of a category the DGSM does not know
    (novel-answer ?n - node ?c - category)      ; a person asked at novel place n may name c
    (asked ?n - node)
    (found-place ?c - category)                 ; the robot is at a place of category c
    (found-room ?c - category))                 ; the robot is in a room of category c
  (:functions
    (total-cost) - number
    (path-cost ?a - node ?b - node) - number
    (category-cost ?n - node ?c - category) - number
    (room-cost ?r - room ?c - category) - number
    (assume-cost ?n - node ?c - category) - number
    (beyond-cost ?n - node ?c - category) - number
    (answer-cost ?n - node ?c - category) - number)

  ; -- global navigation: along a path to a known place --------------------------------------
  (:action move
    :parameters (?from - node ?to - node)
    :precondition (and (at ?from) (path ?from ?to) (explored ?to))
    :effect (and (not (at ?from)) (at ?to)
                 (increase (total-cost) (path-cost ?from ?to))))

  ; -- epistemic exploration: travelling to a placeholder explores it ------------------------
  (:action explore
    :parameters (?from - node ?to - node)
    :precondition (and (at ?from) (path ?from ?to) (placeholder ?to))
    :effect (and (not (at ?from)) (at ?to) (explored ?to)
                 (increase (total-cost) (path-cost ?from ?to))))

  ; -- semantic goals: at a place of a category, in a room of a category ---------------------
  ; the plan bets on the semantic layer's belief and pays -ln P for it
  (:action recognise-place
    :parameters (?n - node ?c - category)
    :precondition (and (at ?n) (of-category ?n ?c))
    :effect (and (found-place ?c)
                 (increase (total-cost) (category-cost ?n ?c))))

  (:action recognise-room
    :parameters (?n - node ?r - room ?c - category)
    :precondition (and (at ?n) (in-room ?n ?r) (room-category ?r ?c))
    :effect (and (found-room ?c)
                 (increase (total-cost) (room-cost ?r ?c))))

  ; -- assumptive exploration: at a placeholder, assume the category the DGSM expects there --
  ; (a place's category is its room's in DASH, so the bet stands for a place and a room)
  (:action assume-category
    :parameters (?n - node ?c - category)
    :precondition (and (at ?n) (placeholder ?n) (expected-category ?n ?c))
    :effect (and (found-place ?c) (found-room ?c)
                 (increase (total-cost) (assume-cost ?n ?c))))

  ; -- assumptive exploration through a door: the placeholder is a doorway, the room behind it of c
  ; (the all-outcomes determinisation of FF-Replan: each outcome of exploring n an action)
  (:action assume-beyond
    :parameters (?n - node ?c - category)
    :precondition (and (at ?n) (placeholder ?n) (expected-beyond ?n ?c))
    :effect (and (found-place ?c) (found-room ?c)
                 (increase (total-cost) (beyond-cost ?n ?c))))

  ; -- human interaction: at a novel place, ask a person what it is --------------------------
  (:action ask-person
    :parameters (?n - node ?c - category)
    :precondition (and (at ?n) (novel ?n) (novel-answer ?n ?c))
    :effect (and (asked ?n) (found-place ?c) (found-room ?c)
                 (increase (total-cost) (answer-cost ?n ?c))))
)
